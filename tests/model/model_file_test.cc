#include "model/model_file.h"

#include <chrono>
#include <cmath>
#include <limits>

#include "common/status_matchers.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "model/model.h"
#include "model/random_init.h"
#include "tests/model/test_util.h"

namespace mdf {
namespace {

using ::mdf::testing::IsOk;
using ::mdf::testing::StatusIs;
using ::mdf::testing::TempPath;
using ::testing::HasSubstr;

SafetensorsMetadata GoodMetadata(const ModelConfig& c) {
  return {{"format", "mdf"},
          {"format_version", "1"},
          {"config", c.ToJson().dump()}};
}

// Writes a safetensors file with arbitrary metadata/tensors and reads it back
// as a model file.
absl::StatusOr<ModelFile> WriteAndRead(const std::string& name,
                                       const TensorMap& tensors,
                                       const SafetensorsMetadata& meta) {
  const std::string path = TempPath(name);
  absl::StatusOr<std::string> bytes = SerializeSafetensors(tensors, meta);
  if (!bytes.ok()) return bytes.status();
  if (absl::Status s = WriteFileBytes(path, *bytes); !s.ok()) return s;
  return ReadModelFile(path);
}

TEST(ModelFileTest, RoundTripsConfigTensorsAndChecksum) {
  const ModelConfig c = TinyConfig();
  const TensorMap t = RandomWeights(c, 3);
  const std::string path = TempPath("roundtrip.safetensors");
  ASSERT_THAT(WriteModelFile(path, c, t), IsOk());
  absl::StatusOr<ModelFile> f = ReadModelFile(path);
  ASSERT_THAT(f, IsOk());
  EXPECT_EQ(f->config.ToJson(), c.ToJson());
  ASSERT_EQ(f->tensors.size(), t.size());
  for (const auto& [name, tensor] : t) {
    EXPECT_EQ(f->tensors.at(name).shape, tensor.shape) << name;
    EXPECT_EQ(f->tensors.at(name).data, tensor.data) << name;
  }
  EXPECT_EQ(f->sha256, Sha256Hex(*ReadFileBytes(path)));
  EXPECT_EQ(f->sha256.size(), 64u);
}

TEST(ModelFileTest, Sha256KnownVector) {
  EXPECT_EQ(Sha256Hex("abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
}

TEST(ModelFileTest, ExpectedTensorsCoverTransformerAndEachCloud) {
  const ModelConfig c = ReferenceConfig();
  const std::vector<TensorSpec> specs = ExpectedTensorShapes(c);
  auto find = [&](const std::string& n) -> std::vector<int64_t> {
    for (const TensorSpec& s : specs) {
      if (s.name == n) return s.shape;
    }
    return {};
  };
  EXPECT_EQ(find("mdf.in_proj.weight"),
            (std::vector<int64_t>{256, 157 + 6 * 64}));
  EXPECT_EQ(find("mdf.blocks.3.attn.qkv.weight"),
            (std::vector<int64_t>{768, 256}));
  EXPECT_EQ(find("mdf.out_proj.weight"), (std::vector<int64_t>{157, 256}));
  EXPECT_EQ(find("pcd.pcd_full.encoder.head.weight"),
            (std::vector<int64_t>{64, 256}));
  EXPECT_EQ(find("pcd.pcd_partial.decoder.fc1.weight"),
            (std::vector<int64_t>{128, 3 + 64 + 32}));
  EXPECT_TRUE(find("pcd.wrench.encoder.fc1.weight").empty());
}

TEST(ModelFileTest, RejectsMissingTensor) {
  const ModelConfig c = TinyConfig();
  TensorMap t = RandomWeights(c, 1);
  t.erase("mdf.ln_f.bias");
  EXPECT_THAT(WriteAndRead("missing.safetensors", t, GoodMetadata(c)),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       HasSubstr("missing tensor 'mdf.ln_f.bias' (expected "
                                 "shape [16])")));
}

TEST(ModelFileTest, RejectsMisShapedTensor) {
  const ModelConfig c = TinyConfig();
  TensorMap t = RandomWeights(c, 1);
  t["mdf.blocks.1.fc1.weight"] = Tensor{{32, 15}, std::vector<float>(480)};
  EXPECT_THAT(WriteAndRead("misshaped.safetensors", t, GoodMetadata(c)),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       HasSubstr("tensor 'mdf.blocks.1.fc1.weight': expected "
                                 "shape [32, 16], got [32, 15]")));
}

TEST(ModelFileTest, RejectsNonFiniteWeights) {
  const ModelConfig c = TinyConfig();
  TensorMap t = RandomWeights(c, 1);
  t["mdf.out_proj.bias"].data[3] = std::numeric_limits<float>::quiet_NaN();
  EXPECT_THAT(WriteAndRead("nan.safetensors", t, GoodMetadata(c)),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       HasSubstr("'mdf.out_proj.bias' has a non-finite value "
                                 "at index 3")));
  t = RandomWeights(c, 1);
  t["pcd.pcd_partial.decoder.fc2.weight"].data[0] =
      std::numeric_limits<float>::infinity();
  EXPECT_THAT(WriteAndRead("inf.safetensors", t, GoodMetadata(c)),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       HasSubstr("pcd.pcd_partial.decoder.fc2.weight")));
}

TEST(ModelFileTest, RejectsUnexpectedTensor) {
  const ModelConfig c = TinyConfig();
  TensorMap t = RandomWeights(c, 1);
  t["ema.mdf.ln_f.bias"] = Tensor{{1}, {0}};
  EXPECT_THAT(WriteAndRead("extra.safetensors", t, GoodMetadata(c)),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       HasSubstr("unexpected tensor 'ema.mdf.ln_f.bias'")));
}

TEST(ModelFileTest, RejectsUnknownFormatVersion) {
  const ModelConfig c = TinyConfig();
  SafetensorsMetadata meta = GoodMetadata(c);
  meta["format_version"] = "7";
  EXPECT_THAT(WriteAndRead("v7.safetensors", RandomWeights(c, 1), meta),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       HasSubstr("unsupported format_version '7' (this build "
                                 "reads: 1)")));
  meta.erase("format_version");
  EXPECT_THAT(WriteAndRead("nov.safetensors", RandomWeights(c, 1), meta),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       HasSubstr("no __metadata__.format_version")));
}

TEST(ModelFileTest, RejectsNonMdfFile) {
  const ModelConfig c = TinyConfig();
  EXPECT_THAT(WriteAndRead("plain.safetensors", RandomWeights(c, 1), {}),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       HasSubstr("not an MDF model file")));
}

TEST(ModelFileTest, RejectsBadConfigNamingField) {
  nlohmann::json j = TinyConfig().ToJson();
  j["transformer"]["t_max"] = 0;
  SafetensorsMetadata meta = GoodMetadata(TinyConfig());
  meta["config"] = j.dump();
  EXPECT_THAT(
      WriteAndRead("badcfg.safetensors", RandomWeights(TinyConfig(), 1), meta),
      StatusIs(absl::StatusCode::kInvalidArgument,
               HasSubstr("__metadata__.config: transformer.t_max")));
  meta["config"] = "{not json";
  EXPECT_THAT(
      WriteAndRead("badjson.safetensors", RandomWeights(TinyConfig(), 1), meta),
      StatusIs(absl::StatusCode::kInvalidArgument,
               HasSubstr("config is not valid JSON")));
}

TEST(ModelFileTest, RejectsTruncatedFileNamingPath) {
  const ModelConfig c = TinyConfig();
  std::string bytes = *SerializeModelFile(c, RandomWeights(c, 1));
  const std::string path = TempPath("truncated.safetensors");
  ASSERT_THAT(WriteFileBytes(path, bytes.substr(0, bytes.size() / 2)), IsOk());
  EXPECT_THAT(
      ReadModelFile(path),
      StatusIs(absl::StatusCode::kDataLoss,
               ::testing::AllOf(HasSubstr(path), HasSubstr("truncated"))));
  // Cut inside the header.
  ASSERT_THAT(WriteFileBytes(path, bytes.substr(0, 100)), IsOk());
  EXPECT_THAT(ReadModelFile(path),
              StatusIs(absl::StatusCode::kDataLoss,
                       HasSubstr("runs past the end of the file")));
}

TEST(ModelFileTest, WriterRefusesInvalidModel) {
  const ModelConfig c = TinyConfig();
  TensorMap t = RandomWeights(c, 1);
  t.erase("mdf.in_proj.weight");
  EXPECT_THAT(WriteModelFile(TempPath("never.safetensors"), c, t),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       HasSubstr("mdf.in_proj.weight")));
}

TEST(ModelFileTest, LoadsReferenceSizeModelWellUnderASecond) {
  const ModelConfig c = ReferenceConfig();
  const std::string path = TempPath("reference.safetensors");
  ASSERT_THAT(WriteModelFile(path, c, RandomWeights(c, 5)), IsOk());
  const auto start = std::chrono::steady_clock::now();
  absl::StatusOr<std::shared_ptr<const Model>> model = Model::Load(path);
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start)
          .count();
  ASSERT_THAT(model, IsOk());
  const double mb = static_cast<double>(ReadFileBytes(path)->size()) / 1e6;
  std::printf("loaded %.1f MB in %.3f s\n", mb, seconds);
  EXPECT_GT(mb, 10.0);
#if defined(__SANITIZE_ADDRESS__) || !defined(NDEBUG)
  // Instrumented or unoptimized builds: the time bound means nothing here.
#else
  EXPECT_LT(seconds, 1.0);
#endif
  EXPECT_EQ((*model)->checksum().size(), 64u);
}

}  // namespace
}  // namespace mdf
