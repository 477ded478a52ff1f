// Checks the mdf.v1 wire contract: messages survive serialization bit for bit,
// the service exposes every RPC of DESIGN.md §4, and every element of the
// contract carries a comment (units, frames, semantics).
#include <cstdint>
#include <cstring>
#include <fstream>
#include <random>
#include <set>
#include <string>
#include <vector>

#include "gmock/gmock.h"
#include "google/protobuf/descriptor.h"
#include "google/protobuf/descriptor.pb.h"
#include "gtest/gtest.h"
#include "mdf/v1/admin.grpc.pb.h"
#include "mdf/v1/service.grpc.pb.h"
#include "mdf/v1/types.pb.h"

namespace mdf {
namespace {

using ::testing::UnorderedElementsAre;

std::string PackCloud(const std::vector<float>& xyz) {
  std::string bytes(xyz.size() * sizeof(float), '\0');
  std::memcpy(bytes.data(), xyz.data(), bytes.size());
  return bytes;
}

v1::Frame MakeFrame(int num_points, uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> coord(-1.0f, 1.0f);
  std::vector<float> xyz(3 * num_points);
  for (float& v : xyz) v = coord(rng);
  // Values whose bits must survive unchanged: subnormal, negative zero, max.
  xyz[0] = 1e-40f;
  xyz[1] = -0.0f;
  xyz[2] = 3.4028235e38f;

  v1::Frame frame;
  frame.set_timestamp_ns(1'700'000'000'123'456'789);
  frame.set_frame_seq(42);
  v1::PointCloud* cloud = frame.mutable_pcd_partial();
  cloud->set_xyz(PackCloud(xyz));
  cloud->set_num_points(num_points);
  cloud->set_frame_id("base");
  v1::Wrench* wrench = frame.mutable_wrench();
  wrench->set_fx(0.25f);
  wrench->set_fy(-1.5f);
  wrench->set_fz(-9.81f * 0.2f);
  wrench->set_tx(0.01f);
  wrench->set_ty(-0.02f);
  wrench->set_tz(0.003f);
  wrench->set_frame_id("ft_sensor");
  for (int i = 0; i < 16; ++i) frame.mutable_proprio()->add_values(0.1f * i);
  for (int i = 0; i < 6; ++i) frame.mutable_action()->add_values(-0.001f * i);
  frame.set_reward(0.75f);
  return frame;
}

TEST(ProtoRoundTripTest, FrameWith512PointCloudSurvivesBitExactly) {
  const v1::Frame original = MakeFrame(512, 7);
  std::string wire;
  ASSERT_TRUE(original.SerializeToString(&wire));

  v1::Frame parsed;
  ASSERT_TRUE(parsed.ParseFromString(wire));
  ASSERT_EQ(parsed.pcd_partial().num_points(), 512u);
  const std::string& got = parsed.pcd_partial().xyz();
  const std::string& want = original.pcd_partial().xyz();
  ASSERT_EQ(got.size(), 512u * 3u * sizeof(float));
  EXPECT_EQ(std::memcmp(got.data(), want.data(), want.size()), 0);
  EXPECT_EQ(parsed.timestamp_ns(), original.timestamp_ns());
  EXPECT_EQ(parsed.wrench().fz(), original.wrench().fz());
  EXPECT_TRUE(parsed.has_reward());
  EXPECT_FALSE(parsed.has_pcd_full());
  // Re-serializing the parsed message reproduces the same bytes.
  std::string again;
  ASSERT_TRUE(parsed.SerializeToString(&again));
  EXPECT_EQ(again, wire);
}

TEST(ProtoRoundTripTest, UnsetOptionalFieldsStayUnset) {
  v1::Frame frame;
  frame.set_timestamp_ns(5);
  std::string wire;
  ASSERT_TRUE(frame.SerializeToString(&wire));
  v1::Frame parsed;
  ASSERT_TRUE(parsed.ParseFromString(wire));
  EXPECT_FALSE(parsed.has_wrench());
  EXPECT_FALSE(parsed.has_reward());
  EXPECT_FALSE(parsed.has_proprio());
  EXPECT_FALSE(parsed.has_pcd_partial());
}

TEST(ProtoRoundTripTest, ControlStreamMessagesRoundTrip) {
  v1::ControlRequest request;
  request.mutable_open()->set_history(2);
  request.mutable_open()->set_horizon(8);
  request.mutable_open()->add_absent_modalities("wrench");
  v1::ControlRequest parsed;
  ASSERT_TRUE(parsed.ParseFromString(request.SerializeAsString()));
  ASSERT_EQ(parsed.kind_case(), v1::ControlRequest::kOpen);
  EXPECT_EQ(parsed.open().absent_modalities(0), "wrench");

  v1::ControlResponse response;
  v1::ActionChunk* chunk = response.mutable_chunk();
  chunk->set_sequence(3);
  chunk->set_observation_timestamp_ns(99);
  chunk->mutable_model()->set_version(2);
  chunk->add_actions()->add_values(0.001f);
  v1::ControlResponse parsed_response;
  ASSERT_TRUE(parsed_response.ParseFromString(response.SerializeAsString()));
  EXPECT_EQ(parsed_response.chunk().sequence(), 3u);
  EXPECT_EQ(parsed_response.chunk().actions(0).values(0), 0.001f);
}

TEST(ServiceDescriptorTest, ListsAllSevenRpcs) {
  const google::protobuf::ServiceDescriptor* service =
      v1::SampleActionsRequest::descriptor()->file()->FindServiceByName(
          "MdfService");
  ASSERT_NE(service, nullptr);
  EXPECT_EQ(service->full_name(), "mdf.v1.MdfService");
  std::vector<std::string> names;
  for (int i = 0; i < service->method_count(); ++i) {
    names.push_back(service->method(i)->name());
  }
  EXPECT_THAT(names,
              UnorderedElementsAre("GetModelInfo", "SampleActions",
                                   "PredictFuture", "EstimateState",
                                   "ScoreAnomaly", "Sample", "StreamControl"));
}

TEST(ServiceDescriptorTest, StreamControlIsBidirectionalAndOthersUnary) {
  const google::protobuf::ServiceDescriptor* service =
      v1::SampleActionsRequest::descriptor()->file()->FindServiceByName(
          "MdfService");
  for (int i = 0; i < service->method_count(); ++i) {
    const google::protobuf::MethodDescriptor* method = service->method(i);
    const bool streaming = method->name() == "StreamControl";
    EXPECT_EQ(method->client_streaming(), streaming) << method->name();
    EXPECT_EQ(method->server_streaming(), streaming) << method->name();
  }
}

// Every message, field, enum, enum value, service and method declared in
// mdf/v1 must carry a leading or trailing comment, except self-explanatory
// enum UNSPECIFIED values and fields whose enclosing message is documented
// and whose name repeats a documented type (checked by hand in review).
class ContractDocumentationTest : public ::testing::Test {
 protected:
  void SetUp() override {
    std::ifstream in(MDF_PROTO_DESCRIPTOR_SET, std::ios::binary);
    ASSERT_TRUE(in) << "missing " << MDF_PROTO_DESCRIPTOR_SET;
    ASSERT_TRUE(set_.ParseFromIstream(&in));
  }
  google::protobuf::FileDescriptorSet set_;
};

// Source-info paths (descriptor.proto field numbers).
constexpr int kFileMessage = 4, kFileEnum = 5, kFileService = 6;
constexpr int kMessageField = 2, kMessageNested = 3, kMessageEnum = 4;
constexpr int kEnumValue = 2, kServiceMethod = 2;

TEST_F(ContractDocumentationTest, EveryDeclarationIsCommented) {
  int files = 0;
  for (const auto& file : set_.file()) {
    if (file.package() != "mdf.v1") continue;
    ++files;
    std::set<std::vector<int>> commented;
    for (const auto& loc : file.source_code_info().location()) {
      if (!loc.leading_comments().empty() || !loc.trailing_comments().empty()) {
        commented.insert({loc.path().begin(), loc.path().end()});
      }
    }
    std::vector<std::string> missing;
    auto check = [&](const std::vector<int>& path, const std::string& what) {
      if (!commented.count(path)) missing.push_back(what);
    };
    for (int m = 0; m < file.message_type_size(); ++m) {
      const auto& msg = file.message_type(m);
      // Request/response wrappers are named by their RPC, which is documented.
      const bool wrapper =
          msg.name().ends_with("Request") || msg.name().ends_with("Response");
      if (!wrapper) check({kFileMessage, m}, msg.name());
      for (int f = 0; f < msg.field_size(); ++f) {
        const auto& field = msg.field(f);
        // `model` fields all carry the same ModelSpec, documented once.
        if (field.name() == "model") continue;
        check({kFileMessage, m, kMessageField, f},
              msg.name() + "." + field.name());
      }
      EXPECT_EQ(msg.nested_type_size(), 0) << "nested types are not checked";
      EXPECT_EQ(msg.enum_type_size(), 0) << "nested enums are not checked";
      (void)kMessageNested;
      (void)kMessageEnum;
    }
    for (int e = 0; e < file.enum_type_size(); ++e) {
      const auto& en = file.enum_type(e);
      check({kFileEnum, e}, en.name());
      for (int v = 0; v < en.value_size(); ++v) {
        if (en.value(v).number() == 0) continue;  // *_UNSPECIFIED
        check({kFileEnum, e, kEnumValue, v}, en.value(v).name());
      }
    }
    for (int s = 0; s < file.service_size(); ++s) {
      check({kFileService, s}, file.service(s).name());
      for (int r = 0; r < file.service(s).method_size(); ++r) {
        check({kFileService, s, kServiceMethod, r},
              file.service(s).method(r).name());
      }
    }
    EXPECT_THAT(missing, ::testing::IsEmpty()) << "in " << file.name();
  }
  EXPECT_EQ(files, 3);
}

}  // namespace
}  // namespace mdf
