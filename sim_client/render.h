// Looking at the cell: PNG images and PLY clouds a person can open.
//
//   - depth image: jet colour map (near = red, far = blue), no return =
//     black, nearest-neighbour upscaled so a 96×96 sensor is visible;
//   - side view: a second, higher-resolution ray-cast view (Lambert shading,
//     coloured by segment) with pcd_partial (red) and pcd_full (green)
//     projected into it, depth-tested against the scene;
//   - PLY (ASCII) of a cloud.
//
// Thread-safety: free functions; the same Bullet caveat as DepthCamera.
#ifndef MDF_SIM_CLIENT_RENDER_H_
#define MDF_SIM_CLIENT_RENDER_H_

#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "common/pointcloud/preprocess.h"
#include "sim_client/camera.h"
#include "sim_client/world.h"

namespace mdf::sim {

struct RgbImage {
  int width = 0, height = 0;
  std::vector<uint8_t> rgb;  // row-major, 3 bytes per pixel
};

absl::Status WritePng(const std::string& path, const RgbImage& image);
absl::Status WritePly(const std::string& path,
                      const pointcloud::PointMatrix& points);

// Depth → colour-mapped image (range normalized to the observed depths),
// upscaled by `scale`.
RgbImage DepthToImage(const DepthImage& depth, float near_m, float far_m,
                      int scale);

// Default side view: looking at the hole from the −y side, 320×240.
CameraConfig SideViewCamera(const Eigen::Vector3d& look_at);

// Shaded scene from `view` with both clouds drawn in.
RgbImage RenderSideView(const World& world, const CameraConfig& view,
                        const pointcloud::PointMatrix& pcd_partial,
                        const pointcloud::PointMatrix& pcd_full);

}  // namespace mdf::sim

#endif  // MDF_SIM_CLIENT_RENDER_H_
