#include "model/safetensors.h"

#include <cstring>

#include "common/status_matchers.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "nlohmann/json.hpp"

namespace mdf {
namespace {

using ::mdf::testing::IsOk;
using ::mdf::testing::StatusIs;
using ::testing::HasSubstr;

TensorMap TwoTensors() {
  TensorMap t;
  t["a"] = Tensor{{2, 3}, {1, 2, 3, 4, 5, 6}};
  t["b.bias"] = Tensor{{2}, {-1.5f, 7.25f}};
  return t;
}

// Builds a file from a hand-written header and data bytes.
std::string Raw(const nlohmann::json& header, const std::string& data) {
  const std::string h = header.dump();
  const uint64_t n = h.size();
  std::string out(8, '\0');
  std::memcpy(out.data(), &n, 8);
  return out + h + data;
}

std::string FloatBytes(std::vector<float> v) {
  return std::string(reinterpret_cast<const char*>(v.data()),
                     v.size() * sizeof(float));
}

TEST(SafetensorsTest, RoundTripsTensorsAndMetadata) {
  absl::StatusOr<std::string> bytes =
      SerializeSafetensors(TwoTensors(), {{"format", "mdf"}, {"x", "{}"}});
  ASSERT_THAT(bytes, IsOk());
  uint64_t n = 0;
  std::memcpy(&n, bytes->data(), 8);
  EXPECT_EQ(n % 8, 0u) << "header padded to 8 bytes";
  absl::StatusOr<SafetensorsContents> back = ParseSafetensors(*bytes);
  ASSERT_THAT(back, IsOk());
  EXPECT_EQ(back->metadata.at("format"), "mdf");
  EXPECT_EQ(back->metadata.at("x"), "{}");
  ASSERT_EQ(back->tensors.size(), 2u);
  EXPECT_EQ(back->tensors.at("a").shape, (std::vector<int64_t>{2, 3}));
  EXPECT_EQ(back->tensors.at("a").data, TwoTensors().at("a").data);
  EXPECT_EQ(back->tensors.at("b.bias").data, TwoTensors().at("b.bias").data);
}

TEST(SafetensorsTest, SerializeRejectsShapeDataMismatch) {
  TensorMap t;
  t["a"] = Tensor{{2, 2}, {1, 2, 3}};
  EXPECT_THAT(SerializeSafetensors(t, {}),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("'a'")));
}

TEST(SafetensorsTest, RejectsShortFile) {
  EXPECT_THAT(ParseSafetensors("abc"),
              StatusIs(absl::StatusCode::kDataLoss,
                       HasSubstr("shorter than the 8-byte header length")));
}

TEST(SafetensorsTest, RejectsHeaderLengthPastEnd) {
  std::string bytes = *SerializeSafetensors(TwoTensors(), {});
  const uint64_t n = 1u << 20;
  std::memcpy(bytes.data(), &n, 8);
  EXPECT_THAT(ParseSafetensors(bytes),
              StatusIs(absl::StatusCode::kDataLoss,
                       HasSubstr("runs past the end of the file")));
}

TEST(SafetensorsTest, RejectsOversizeHeaderLength) {
  std::string bytes = *SerializeSafetensors(TwoTensors(), {});
  const uint64_t n = uint64_t{1} << 40;
  std::memcpy(bytes.data(), &n, 8);
  EXPECT_THAT(
      ParseSafetensors(bytes),
      StatusIs(absl::StatusCode::kDataLoss, HasSubstr("exceeds the limit")));
}

TEST(SafetensorsTest, RejectsZeroHeaderLength) {
  EXPECT_THAT(
      ParseSafetensors(std::string(16, '\0')),
      StatusIs(absl::StatusCode::kDataLoss, HasSubstr("header length is 0")));
}

TEST(SafetensorsTest, RejectsMalformedJson) {
  std::string bytes(8, '\0');
  const uint64_t n = 5;
  std::memcpy(bytes.data(), &n, 8);
  bytes += "{\"a\":";
  EXPECT_THAT(ParseSafetensors(bytes),
              StatusIs(absl::StatusCode::kDataLoss,
                       HasSubstr("not a valid JSON object")));
}

TEST(SafetensorsTest, RejectsTruncatedData) {
  const std::string bytes = *SerializeSafetensors(TwoTensors(), {});
  EXPECT_THAT(ParseSafetensors(bytes.substr(0, bytes.size() - 4)),
              StatusIs(absl::StatusCode::kDataLoss,
                       HasSubstr("the file is truncated")));
}

TEST(SafetensorsTest, RejectsOverlappingOffsets) {
  const nlohmann::json h = {
      {"a", {{"dtype", "F32"}, {"shape", {2}}, {"data_offsets", {0, 8}}}},
      {"b", {{"dtype", "F32"}, {"shape", {2}}, {"data_offsets", {4, 12}}}}};
  EXPECT_THAT(ParseSafetensors(Raw(h, FloatBytes({1, 2, 3}))),
              StatusIs(absl::StatusCode::kDataLoss, HasSubstr("overlap")));
}

TEST(SafetensorsTest, RejectsOutOfRangeOffsets) {
  const nlohmann::json h = {
      {"a", {{"dtype", "F32"}, {"shape", {2}}, {"data_offsets", {8, 4}}}}};
  EXPECT_THAT(ParseSafetensors(Raw(h, FloatBytes({1, 2}))),
              StatusIs(absl::StatusCode::kDataLoss, HasSubstr("< begin")));
}

TEST(SafetensorsTest, RejectsGapAndTrailingBytes) {
  const nlohmann::json gap = {
      {"a", {{"dtype", "F32"}, {"shape", {1}}, {"data_offsets", {4, 8}}}}};
  EXPECT_THAT(ParseSafetensors(Raw(gap, FloatBytes({1, 2}))),
              StatusIs(absl::StatusCode::kDataLoss, HasSubstr("gap")));
  const nlohmann::json trailing = {
      {"a", {{"dtype", "F32"}, {"shape", {1}}, {"data_offsets", {0, 4}}}}};
  EXPECT_THAT(ParseSafetensors(Raw(trailing, FloatBytes({1, 2}))),
              StatusIs(absl::StatusCode::kDataLoss, HasSubstr("trailing")));
}

TEST(SafetensorsTest, RejectsSizeShapeMismatch) {
  const nlohmann::json h = {
      {"a", {{"dtype", "F32"}, {"shape", {3}}, {"data_offsets", {0, 8}}}}};
  EXPECT_THAT(ParseSafetensors(Raw(h, FloatBytes({1, 2}))),
              StatusIs(absl::StatusCode::kDataLoss,
                       HasSubstr("'a' has 8 bytes, but F32 shape [3]")));
}

TEST(SafetensorsTest, RejectsUnsupportedDtype) {
  const nlohmann::json h = {
      {"a", {{"dtype", "F16"}, {"shape", {2}}, {"data_offsets", {0, 4}}}}};
  EXPECT_THAT(ParseSafetensors(Raw(h, std::string(4, '\0'))),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       HasSubstr("unsupported dtype F16")));
}

TEST(SafetensorsTest, RejectsNonStringMetadata) {
  const nlohmann::json h = {{"__metadata__", {{"v", 1}}}};
  EXPECT_THAT(ParseSafetensors(Raw(h, "")),
              StatusIs(absl::StatusCode::kDataLoss, HasSubstr("'v'")));
}

TEST(SafetensorsTest, MissingFileIsNotFound) {
  EXPECT_THAT(ReadFileBytes("/nonexistent/x.safetensors"),
              StatusIs(absl::StatusCode::kNotFound));
}

}  // namespace
}  // namespace mdf
