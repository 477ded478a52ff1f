#include "model/train/h5_dataset.h"

#include <hdf5.h>

#include <unistd.h>

#include <cmath>
#include <string>
#include <vector>

#include "common/status_matchers.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "nlohmann/json.hpp"

namespace mdf::train {
namespace {

using ::mdf::testing::IsOk;
using ::mdf::testing::StatusIs;
using ::testing::ElementsAre;
using ::testing::HasSubstr;

std::string TempPath(const std::string& name) {
  return ::testing::TempDir() + "/" + std::to_string(::getpid()) + "_" + name;
}

Episode MakeEpisode(const std::string& name, int L, float base) {
  Episode e;
  e.name = name;
  e.num_samples = L;
  e.seed = 42;
  e.success = true;
  e.obs["wrench"] = {{L, 6}, std::vector<float>(size_t(L) * 6)};
  e.obs["pcd_full"] = {{L, 4, 3}, std::vector<float>(size_t(L) * 12)};
  for (size_t i = 0; i < e.obs["wrench"].data.size(); ++i) {
    e.obs["wrench"].data[i] = base + 0.5f * i;
  }
  for (size_t i = 0; i < e.obs["pcd_full"].data.size(); ++i) {
    e.obs["pcd_full"].data[i] = -base - 0.25f * i;
  }
  e.actions = {{L, 6}, std::vector<float>(size_t(L) * 6, base)};
  e.rewards.assign(L, 0.5f);
  e.dones.assign(L, 0);
  e.dones.back() = 1;
  return e;
}

TEST(H5DatasetTest, WrittenEpisodesReadBackIdentically) {
  const std::string path = TempPath("roundtrip.h5");
  {
    auto writer = H5DatasetWriter::Create(path, R"({"task":"t"})", "[]");
    ASSERT_THAT(writer, IsOk());
    ASSERT_THAT((*writer)->WriteEpisode(MakeEpisode("demo_0", 5, 1.0f)),
                IsOk());
    ASSERT_THAT((*writer)->WriteEpisode(MakeEpisode("demo_10", 3, 2.0f)),
                IsOk());
    ASSERT_THAT((*writer)->WriteEpisode(MakeEpisode("demo_2", 4, 3.0f)),
                IsOk());
    ASSERT_THAT((*writer)->Close({"demo_0", "demo_10"}, {"demo_2"}), IsOk());
  }
  auto reader = H5DatasetReader::Open(path);
  ASSERT_THAT(reader, IsOk());
  EXPECT_EQ((*reader)->env_json(), R"({"task":"t"})");
  EXPECT_EQ((*reader)->modalities_json(), "[]");
  // Sorted by demo index, not lexicographically.
  EXPECT_THAT((*reader)->episode_names(),
              ElementsAre("demo_0", "demo_2", "demo_10"));
  EXPECT_THAT((*reader)->train_names(), ElementsAre("demo_0", "demo_10"));
  EXPECT_THAT((*reader)->valid_names(), ElementsAre("demo_2"));
  auto ep = (*reader)->ReadEpisode("demo_10");
  ASSERT_THAT(ep, IsOk());
  const Episode want = MakeEpisode("demo_10", 3, 2.0f);
  EXPECT_EQ(ep->num_samples, 3);
  EXPECT_EQ(ep->seed, 42);
  EXPECT_TRUE(ep->success);
  EXPECT_EQ(ep->obs.at("wrench").shape, want.obs.at("wrench").shape);
  EXPECT_EQ(ep->obs.at("wrench").data, want.obs.at("wrench").data);
  EXPECT_EQ(ep->obs.at("pcd_full").shape, (std::vector<int64_t>{3, 4, 3}));
  EXPECT_EQ(ep->obs.at("pcd_full").data, want.obs.at("pcd_full").data);
  EXPECT_EQ(ep->actions.data, want.actions.data);
  EXPECT_EQ(ep->rewards, want.rewards);
  EXPECT_EQ(ep->dones, want.dones);
}

TEST(H5DatasetTest, WriterRejectsInconsistentEpisodes) {
  const std::string path = TempPath("bad.h5");
  auto writer = H5DatasetWriter::Create(path, "{}", "[]");
  ASSERT_THAT(writer, IsOk());
  Episode e = MakeEpisode("demo_0", 4, 0.0f);
  e.obs["wrench"].data.pop_back();
  EXPECT_THAT(
      (*writer)->WriteEpisode(e),
      StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("obs/wrench")));
  ASSERT_THAT((*writer)->WriteEpisode(MakeEpisode("demo_0", 4, 0.0f)), IsOk());
  EXPECT_THAT(
      (*writer)->WriteEpisode(MakeEpisode("demo_0", 4, 0.0f)),
      StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("written twice")));
  EXPECT_THAT(
      (*writer)->Close({"demo_7"}, {}),
      StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("demo_7")));
}

TEST(H5DatasetTest, ReaderReportsMissingFileAndEpisode) {
  EXPECT_THAT(H5DatasetReader::Open(TempPath("does_not_exist.h5")),
              StatusIs(absl::StatusCode::kNotFound));
  const std::string path = TempPath("one.h5");
  {
    auto writer = H5DatasetWriter::Create(path, "{}", "[]");
    ASSERT_THAT(writer, IsOk());
    ASSERT_THAT((*writer)->WriteEpisode(MakeEpisode("demo_0", 2, 0.0f)),
                IsOk());
    ASSERT_THAT((*writer)->Close({"demo_0"}, {}), IsOk());
  }
  auto reader = H5DatasetReader::Open(path);
  ASSERT_THAT(reader, IsOk());
  EXPECT_THAT((*reader)->ReadEpisode("demo_1"),
              StatusIs(absl::StatusCode::kNotFound, HasSubstr("demo_1")));
}

// A file written the way h5py / another writer might: float64 arrays,
// int32 attributes, variable-length string masks, no dones, an h5py bool.
TEST(H5DatasetTest, ReaderAcceptsOtherWritersConventions) {
  const std::string path = TempPath("foreign.h5");
  {
    const hid_t f =
        H5Fcreate(path.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT);
    ASSERT_GE(f, 0);
    const hid_t data =
        H5Gcreate2(f, "data", H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT);
    const hid_t demo =
        H5Gcreate2(data, "demo_0", H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT);
    const hid_t obs =
        H5Gcreate2(demo, "obs", H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT);
    const hid_t scalar = H5Screate(H5S_SCALAR);
    const int32_t n = 2;
    const hid_t attr = H5Acreate2(demo, "num_samples", H5T_STD_I32LE, scalar,
                                  H5P_DEFAULT, H5P_DEFAULT);
    H5Awrite(attr, H5T_NATIVE_INT32, &n);
    H5Aclose(attr);
    const double actions[2][6] = {{1, 2, 3, 4, 5, 6}, {7, 8, 9, 10, 11, 12}};
    const hsize_t adims[2] = {2, 6};
    const hid_t aspace = H5Screate_simple(2, adims, nullptr);
    hid_t set = H5Dcreate2(demo, "actions", H5T_IEEE_F64LE, aspace, H5P_DEFAULT,
                           H5P_DEFAULT, H5P_DEFAULT);
    H5Dwrite(set, H5T_NATIVE_DOUBLE, H5S_ALL, H5S_ALL, H5P_DEFAULT, actions);
    H5Dclose(set);
    set = H5Dcreate2(obs, "wrench", H5T_IEEE_F64LE, aspace, H5P_DEFAULT,
                     H5P_DEFAULT, H5P_DEFAULT);
    H5Dwrite(set, H5T_NATIVE_DOUBLE, H5S_ALL, H5S_ALL, H5P_DEFAULT, actions);
    H5Dclose(set);
    const double rewards[2] = {0.25, 0.75};
    const hsize_t rdims[1] = {2};
    const hid_t rspace = H5Screate_simple(1, rdims, nullptr);
    set = H5Dcreate2(demo, "rewards", H5T_IEEE_F64LE, rspace, H5P_DEFAULT,
                     H5P_DEFAULT, H5P_DEFAULT);
    H5Dwrite(set, H5T_NATIVE_DOUBLE, H5S_ALL, H5S_ALL, H5P_DEFAULT, rewards);
    H5Dclose(set);
    const hid_t mask =
        H5Gcreate2(f, "mask", H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT);
    const hid_t vstr = H5Tcopy(H5T_C_S1);
    H5Tset_size(vstr, H5T_VARIABLE);
    const hsize_t mdims[1] = {1};
    const hid_t mspace = H5Screate_simple(1, mdims, nullptr);
    set = H5Dcreate2(mask, "train", vstr, mspace, H5P_DEFAULT, H5P_DEFAULT,
                     H5P_DEFAULT);
    const char* name = "demo_0";
    H5Dwrite(set, vstr, H5S_ALL, H5S_ALL, H5P_DEFAULT, &name);
    H5Dclose(set);
    for (hid_t id : {mspace, rspace, aspace, scalar}) H5Sclose(id);
    H5Tclose(vstr);
    for (hid_t id : {mask, obs, demo, data}) H5Gclose(id);
    H5Fclose(f);
  }
  auto reader = H5DatasetReader::Open(path);
  ASSERT_THAT(reader, IsOk());
  EXPECT_THAT((*reader)->train_names(), ElementsAre("demo_0"));
  EXPECT_TRUE((*reader)->valid_names().empty());
  auto ep = (*reader)->ReadEpisode("demo_0");
  ASSERT_THAT(ep, IsOk());
  EXPECT_EQ(ep->num_samples, 2);
  EXPECT_EQ(ep->actions.shape, (std::vector<int64_t>{2, 6}));
  EXPECT_FLOAT_EQ(ep->actions.data[11], 12.0f);
  EXPECT_FLOAT_EQ(ep->obs.at("wrench").data[6], 7.0f);
  EXPECT_THAT(ep->rewards, ElementsAre(0.25f, 0.75f));
  EXPECT_THAT(ep->dones, ElementsAre(0, 1));  // Synthesized: last frame.
}

void WriteShard(const std::string& path, const std::string& env, float base) {
  auto writer = H5DatasetWriter::Create(path, env, "[]");
  ASSERT_THAT(writer, IsOk());
  ASSERT_THAT((*writer)->WriteEpisode(MakeEpisode("demo_0", 4, base)), IsOk());
  ASSERT_THAT((*writer)->WriteEpisode(MakeEpisode("demo_1", 3, base + 1)),
              IsOk());
  ASSERT_THAT((*writer)->Close({"demo_0"}, {"demo_1"}), IsOk());
}

TEST(ReadDatasetShardsTest, ShardsReadTogetherWithUniqueNames) {
  const std::string a = TempPath("shard_a.h5");
  const std::string b = TempPath("shard_b.h5");
  WriteShard(a, R"({"task":"t"})", 1.0f);
  WriteShard(b, R"({"task":"t"})", 5.0f);

  auto one = ReadDatasetShards(a);
  ASSERT_THAT(one, IsOk());
  ASSERT_EQ(one->train.size(), 1u);
  EXPECT_EQ(one->train[0].name, "demo_0");  // single file: names unchanged

  auto both = ReadDatasetShards(a + "," + b);
  ASSERT_THAT(both, IsOk());
  ASSERT_EQ(both->train.size(), 2u);
  ASSERT_EQ(both->valid.size(), 2u);
  EXPECT_EQ(both->train[0].name, "0/demo_0");
  EXPECT_EQ(both->train[1].name, "1/demo_0");
  EXPECT_EQ(both->valid[1].name, "1/demo_1");
  // The second shard's data, not a second copy of the first.
  EXPECT_EQ(both->train[1].actions.data[0], 5.0f);
  EXPECT_EQ(both->env_json, R"({"task":"t"})");
}

TEST(ReadDatasetShardsTest, RejectsShardsFromDifferentCells) {
  const std::string a = TempPath("shard_env_a.h5");
  const std::string b = TempPath("shard_env_b.h5");
  WriteShard(a, R"({"task":"t","clearance":0.0005})", 1.0f);
  WriteShard(b, R"({"task":"t","clearance":0.0002})", 1.0f);
  EXPECT_THAT(ReadDatasetShards(a + "," + b),
              StatusIs(absl::StatusCode::kFailedPrecondition,
                       HasSubstr("shard_env_b.h5")));
  EXPECT_THAT(ReadDatasetShards(""),
              StatusIs(absl::StatusCode::kInvalidArgument));
}

TEST(ReadDatasetShardsTest, MixesExpertsOfOneCellAndListsThem) {
  const std::string a = TempPath("shard_expert_a.h5");
  const std::string b = TempPath("shard_expert_b.h5");
  const std::string c = TempPath("shard_expert_c.h5");
  WriteShard(a, R"({"task":"t","expert":{"dart_noise_std":0}})", 1.0f);
  WriteShard(b, R"({"expert":{"dart_noise_std":0.0015},"task":"t"})", 2.0f);
  WriteShard(c, R"({"task":"u","expert":{"dart_noise_std":0}})", 3.0f);
  auto both = ReadDatasetShards(a + "," + b);
  ASSERT_THAT(both, IsOk());
  EXPECT_EQ(both->train.size(), 2u);
  EXPECT_EQ(both->env_json,
            R"({"experts":[{"dart_noise_std":0},{"dart_noise_std":0.0015}],)"
            R"("task":"t"})");
  // Same experts: the first shard's env as it is.
  auto same = ReadDatasetShards(a + "," + a);
  ASSERT_THAT(same, IsOk());
  EXPECT_EQ(same->env_json, R"({"task":"t","expert":{"dart_noise_std":0}})");
  // The cell itself must still agree.
  EXPECT_THAT(ReadDatasetShards(a + "," + c),
              StatusIs(absl::StatusCode::kFailedPrecondition,
                       HasSubstr("shard_expert_c.h5")));
}

}  // namespace
}  // namespace mdf::train
