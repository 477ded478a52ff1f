#include "sim_client/render.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <memory>

#include "BulletCollision/CollisionDispatch/btCollisionWorld.h"
#include "absl/strings/str_cat.h"
#include "png.h"

namespace mdf::sim {
namespace {

struct FileCloser {
  void operator()(FILE* f) const { std::fclose(f); }
};

}  // namespace

absl::Status WritePng(const std::string& path, const RgbImage& image) {
  std::unique_ptr<FILE, FileCloser> f(std::fopen(path.c_str(), "wb"));
  if (!f) return absl::UnavailableError(absl::StrCat("cannot write ", path));
  png_structp png =
      png_create_write_struct(PNG_LIBPNG_VER_STRING, nullptr, nullptr, nullptr);
  png_infop info = png != nullptr ? png_create_info_struct(png) : nullptr;
  if (png == nullptr || info == nullptr) {
    png_destroy_write_struct(&png, &info);
    return absl::InternalError("libpng init failed");
  }
  // libpng reports errors by longjmp back to here; no object with a
  // destructor is created between this point and the end of the writes.
  if (setjmp(png_jmpbuf(png))) {
    png_destroy_write_struct(&png, &info);
    return absl::InternalError(absl::StrCat("libpng failed writing ", path));
  }
  png_init_io(png, f.get());
  png_set_IHDR(png, info, image.width, image.height, 8, PNG_COLOR_TYPE_RGB,
               PNG_INTERLACE_NONE, PNG_COMPRESSION_TYPE_DEFAULT,
               PNG_FILTER_TYPE_DEFAULT);
  png_write_info(png, info);
  for (int y = 0; y < image.height; ++y) {
    png_write_row(
        png, const_cast<png_bytep>(image.rgb.data() +
                                   static_cast<size_t>(y) * image.width * 3));
  }
  png_write_end(png, nullptr);
  png_destroy_write_struct(&png, &info);
  return absl::OkStatus();
}

absl::Status WritePly(const std::string& path,
                      const pointcloud::PointMatrix& points) {
  std::ofstream out(path);
  if (!out) return absl::UnavailableError(absl::StrCat("cannot write ", path));
  out << "ply\nformat ascii 1.0\nelement vertex " << points.rows()
      << "\nproperty float x\nproperty float y\nproperty float z\n"
         "end_header\n";
  for (Eigen::Index i = 0; i < points.rows(); ++i) {
    out << points(i, 0) << ' ' << points(i, 1) << ' ' << points(i, 2) << '\n';
  }
  return out.good() ? absl::OkStatus()
                    : absl::DataLossError(absl::StrCat("short write ", path));
}

RgbImage DepthToImage(const DepthImage& depth, float near_m, float far_m,
                      int scale) {
  RgbImage img;
  img.width = depth.width * scale;
  img.height = depth.height * scale;
  img.rgb.assign(static_cast<size_t>(img.width) * img.height * 3, 0);
  // Normalize over the observed range so the scene uses the full grey scale.
  float lo = far_m, hi = near_m;
  for (float d : depth.depth) {
    if (d > 0) {
      lo = std::min(lo, d);
      hi = std::max(hi, d);
    }
  }
  const float span = std::max(1e-3f, hi - lo);
  for (int y = 0; y < img.height; ++y) {
    for (int x = 0; x < img.width; ++x) {
      const float d = depth.at(x / scale, y / scale);
      uint8_t* p = &img.rgb[(static_cast<size_t>(y) * img.width + x) * 3];
      if (d <= 0) continue;  // no return: black
      // "Jet" colour map, near = red, far = blue: easier to read than grey.
      const float t = 1.0f - (d - lo) / span;
      const float ch[3] = {1.5f - std::abs(4 * t - 3),
                           1.5f - std::abs(4 * t - 2),
                           1.5f - std::abs(4 * t - 1)};
      for (int k = 0; k < 3; ++k) {
        p[k] = static_cast<uint8_t>(255 * std::clamp(ch[k], 0.0f, 1.0f));
      }
    }
  }
  return img;
}

CameraConfig SideViewCamera(const Eigen::Vector3d& look_at) {
  CameraConfig c;
  c.width = 320;
  c.height = 240;
  c.fov_y_deg = 30;
  c.target = look_at + Eigen::Vector3d(0, 0, 0.05);
  c.position = look_at + Eigen::Vector3d(0.05, -0.55, 0.22);
  return c;
}

RgbImage RenderSideView(const World& world, const CameraConfig& view,
                        const pointcloud::PointMatrix& pcd_partial,
                        const pointcloud::PointMatrix& pcd_full) {
  static constexpr uint8_t kColors[][3] = {
      {150, 130, 110},  // table
      {70, 110, 190},   // fixture
      {230, 120, 40},   // arm
      {60, 60, 60},     // tool
      {200, 200, 210},  // peg
      {160, 60, 170},   // distractor
  };
  RgbImage img;
  img.width = view.width;
  img.height = view.height;
  img.rgb.assign(static_cast<size_t>(img.width) * img.height * 3, 255);
  std::vector<float> zbuf(static_cast<size_t>(img.width) * img.height, 1e9f);
  const Eigen::Isometry3d pose = view.Pose();
  const double f = view.fx();
  const Eigen::Vector3d light = Eigen::Vector3d(0.3, -0.6, 1.0).normalized();
  const btVector3 from(view.position.x(), view.position.y(), view.position.z());
  const btCollisionWorld& cw = world.collision_world();
  for (int v = 0; v < view.height; ++v) {
    for (int u = 0; u < view.width; ++u) {
      const Eigen::Vector3d d((u + 0.5 - view.cx()) / f,
                              (v + 0.5 - view.cy()) / f, 1.0);
      const Eigen::Vector3d end = pose * (d * view.far_m);
      const btVector3 to(end.x(), end.y(), end.z());
      btCollisionWorld::ClosestRayResultCallback cb(from, to);
      cb.m_collisionFilterGroup = -1;
      cb.m_collisionFilterMask = -1;
      cw.rayTest(from, to, cb);
      const size_t idx = static_cast<size_t>(v) * img.width + u;
      uint8_t* p = &img.rgb[idx * 3];
      if (!cb.hasHit()) {
        p[0] = 235;
        p[1] = 240;
        p[2] = 250;
        continue;
      }
      zbuf[idx] = static_cast<float>(cb.m_closestHitFraction * view.far_m);
      const int seg = std::clamp(cb.m_collisionObject->getUserIndex(), 0, 5);
      const Eigen::Vector3d n(cb.m_hitNormalWorld.x(), cb.m_hitNormalWorld.y(),
                              cb.m_hitNormalWorld.z());
      const double shade = 0.35 + 0.65 * std::abs(n.dot(light));
      for (int k = 0; k < 3; ++k) {
        p[k] = static_cast<uint8_t>(std::min(255.0, kColors[seg][k] * shade));
      }
    }
  }
  // Splat points as 2×2 dots, depth-tested with a small bias so that points
  // lying on a surface are drawn.
  auto draw = [&](const pointcloud::PointMatrix& pts, const uint8_t c[3]) {
    const Eigen::Isometry3d inv = pose.inverse();
    for (Eigen::Index i = 0; i < pts.rows(); ++i) {
      const Eigen::Vector3d pc =
          inv * Eigen::Vector3d(pts.row(i).transpose().cast<double>());
      if (pc.z() <= view.near_m) continue;
      const int u = static_cast<int>(f * pc.x() / pc.z() + view.cx());
      const int v = static_cast<int>(f * pc.y() / pc.z() + view.cy());
      for (int dv = 0; dv < 2; ++dv) {
        for (int du = 0; du < 2; ++du) {
          const int x = u + du, y = v + dv;
          if (x < 0 || y < 0 || x >= img.width || y >= img.height) continue;
          const size_t idx = static_cast<size_t>(y) * img.width + x;
          if (pc.z() > zbuf[idx] + 0.004) continue;
          std::copy(c, c + 3, &img.rgb[idx * 3]);
        }
      }
    }
  };
  static constexpr uint8_t kFull[3] = {30, 170, 60};
  static constexpr uint8_t kPartial[3] = {220, 20, 30};
  draw(pcd_full, kFull);
  draw(pcd_partial, kPartial);
  return img;
}

}  // namespace mdf::sim
