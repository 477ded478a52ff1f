// End-to-end smoke of both training stages on a tiny synthetic dataset:
// files are produced, load into the Eigen engine, carry provenance and
// normalization, checkpoints resume, and errors are clear statuses.
#include <unistd.h>

#include "model/train/trainer.h"

#include <filesystem>
#include <functional>
#include <string>

#include "common/pointcloud/params.h"
#include "common/status_matchers.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "model/model.h"
#include "model/safetensors.h"
#include "model/train/h5_dataset.h"
#include "model/train/synth.h"

namespace mdf::train {
namespace {

using ::mdf::testing::IsOk;
using ::mdf::testing::StatusIs;
using ::testing::HasSubstr;

// The suite's dataset size: 6 episodes x 12 frames, 256-point clouds.
SynthOptions SmallSynth(uint64_t seed) {
  SynthOptions so;
  so.num_episodes = 6;
  so.episode_length = 12;
  so.num_points = 256;
  so.seed = seed;
  so.valid_fraction = 0.34;
  return so;
}

class TrainerTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    SetTorchThreads(1);
    data_ = ::testing::TempDir() + "/" + std::to_string(::getpid()) +
            "_trainer_test.h5";
    ASSERT_THAT(WriteSynthDataset(data_, SmallSynth(/*seed=*/1)), IsOk());
  }

  static AeOptions Ae(const std::string& out) {
    AeOptions o;
    o.data_path = data_;
    o.out_path =
        ::testing::TempDir() + "/" + std::to_string(::getpid()) + "_" + out;
    o.latent_dim = 8;
    o.pcd.decoder_hidden_dim = 16;
    o.pcd.decoder_time_dim = 8;
    o.decoder_points = 32;
    o.optim.steps = 3;
    o.optim.batch_size = 2;
    o.optim.warmup_steps = 1;
    o.optim.progress = false;
    o.optim.checkpoint_every = 0;
    return o;
  }

  static MdfOptions Mdf(const std::string& ae, const std::string& out) {
    MdfOptions o;
    o.data_path = data_;
    o.ae_path = ae;
    o.out_path =
        ::testing::TempDir() + "/" + std::to_string(::getpid()) + "_" + out;
    o.transformer.d_model = 16;
    o.transformer.num_layers = 1;
    o.transformer.num_heads = 2;
    o.transformer.d_ff = 32;
    o.transformer.t_max = 6;
    o.transformer.noise_embed_dim = 8;
    o.transformer.noise_hidden_dim = 4;
    o.nominal_windows = 2;
    o.optim.steps = 6;
    o.optim.batch_size = 8;
    o.optim.warmup_steps = 2;
    o.optim.eval_every = 3;
    o.optim.checkpoint_every = 3;
    o.optim.progress = false;
    return o;
  }

  static std::string data_;
};

std::string TrainerTest::data_;

TEST_F(TrainerTest, BothStagesProduceAServableModelWithProvenance) {
  const AeOptions ae = Ae("ae.safetensors");
  auto ae_report = TrainAutoencoder(ae);
  ASSERT_THAT(ae_report, IsOk());
  EXPECT_EQ(ae_report->steps, 3);
  const MdfOptions mo = Mdf(ae.out_path, "model.safetensors");
  auto report = TrainMdf(mo);
  ASSERT_THAT(report, IsOk());
  EXPECT_EQ(report->steps, 6);
  EXPECT_TRUE(std::isfinite(report->valid_loss));
  EXPECT_TRUE(std::filesystem::exists(mo.out_path + ".ckpt"));

  auto model = Model::Load(mo.out_path);
  ASSERT_THAT(model, IsOk());
  const ModelConfig& c = (*model)->config();
  ASSERT_EQ(c.num_modalities(), 6);
  EXPECT_EQ(c.modalities[0].name, "pcd_partial");
  EXPECT_EQ(c.modalities[0].feature_dim, 8);
  EXPECT_EQ(c.modalities[0].num_points, 256);
  EXPECT_EQ(c.modalities[3].name, "action");
  EXPECT_EQ(c.feature_dim(), 8 + 8 + 6 + 6 + 16 + 1);
  // Train-split statistics, not identity: the EE x position is near 0.5 m.
  EXPECT_NEAR(c.modalities[4].mean[0], 0.5, 0.1);
  EXPECT_EQ(c.provenance.at("data"), data_);
  EXPECT_EQ(c.provenance.at("steps"), 6);
  EXPECT_EQ(c.provenance.at("level_sampler"), "iid_uniform");
  EXPECT_EQ(c.provenance.at("ae_provenance").at("steps"), 3);
  EXPECT_EQ(c.env.at("task"), "synthetic_peg_insertion");
  EXPECT_TRUE(c.modalities[2].anomaly_nominal.has_value());
}

TEST_F(TrainerTest, ResumeContinuesFromTheCheckpoint) {
  const AeOptions ae = Ae("ae_resume.safetensors");
  ASSERT_THAT(TrainAutoencoder(ae), IsOk());
  MdfOptions mo = Mdf(ae.out_path, "resume.safetensors");
  ASSERT_THAT(TrainMdf(mo), IsOk());  // 6 steps, checkpoint at 6.
  mo.optim.steps = 9;
  mo.optim.resume = true;
  auto report = TrainMdf(mo);
  ASSERT_THAT(report, IsOk());
  EXPECT_EQ(report->steps, 9);
  auto model = Model::Load(mo.out_path);
  ASSERT_THAT(model, IsOk());
  EXPECT_EQ((*model)->config().provenance.at("steps"), 9);
  // Resuming a finished run only rewrites the file (e.g. with new sampling
  // defaults) and keeps the run's losses in its provenance.
  mo.default_eta = 1.0;
  report = TrainMdf(mo);
  ASSERT_THAT(report, IsOk());
  EXPECT_EQ(report->steps, 9);
  EXPECT_TRUE(std::isfinite(report->train_loss));
  EXPECT_TRUE(std::isfinite(report->valid_loss));
  model = Model::Load(mo.out_path);
  ASSERT_THAT(model, IsOk());
  EXPECT_EQ((*model)->config().default_eta, 1.0);
  EXPECT_TRUE((*model)->config().provenance.at("train_loss").is_number());
}

TEST_F(TrainerTest, BinaryMaskBaselineTrainsWithoutPointClouds) {
  MdfOptions mo = Mdf("", "binary.safetensors");
  mo.modalities = {"wrench", "action", "proprio", "reward"};
  mo.level_sampler = LevelSamplerKind::kBinaryMask;
  auto report = TrainMdf(mo);
  ASSERT_THAT(report, IsOk());
  auto model = Model::Load(mo.out_path);
  ASSERT_THAT(model, IsOk());
  EXPECT_EQ((*model)->config().provenance.at("level_sampler"), "binary_mask");
}

TEST_F(TrainerTest, PolicyWindowsWithDiscardedPastActionsAreRecorded) {
  MdfOptions mo = Mdf("", "policy_windows.safetensors");
  mo.modalities = {"wrench", "action", "proprio", "reward"};
  mo.policy_window_fraction = 0.5;
  mo.discard_past_actions = true;
  mo.policy_dropout_modalities = {"wrench"};
  mo.policy_dropout_fraction = 0.25;
  mo.policy_noise_modalities = {"wrench"};
  mo.policy_noise_fraction = 0.5;
  mo.policy_noise_max_level = 300;
  auto report = TrainMdf(mo);
  ASSERT_THAT(report, IsOk());
  EXPECT_TRUE(std::isfinite(report->valid_loss));
  auto model = Model::Load(mo.out_path);
  ASSERT_THAT(model, IsOk());
  const ModelConfig& c = (*model)->config();
  // The server reads this and discards history actions in policy mode.
  EXPECT_FALSE(c.policy_conditions_on_past_actions);
  EXPECT_EQ(c.provenance.at("policy_window_fraction"), 0.5);
  EXPECT_EQ(c.provenance.at("discard_past_actions"), true);
  EXPECT_EQ(c.provenance.at("policy_dropout_fraction"), 0.25);
  EXPECT_EQ(c.provenance.at("policy_dropout_modalities"),
            nlohmann::json::array({"wrench"}));
  EXPECT_EQ(c.provenance.at("policy_noise_fraction"), 0.5);
  EXPECT_EQ(c.provenance.at("policy_noise_max_level"), 300);
  EXPECT_EQ(c.provenance.at("policy_noise_modalities"),
            nlohmann::json::array({"wrench"}));
}

TEST_F(TrainerTest, ErrorsNameTheProblem) {
  MdfOptions mo = Mdf("", "err.safetensors");
  EXPECT_THAT(TrainMdf(mo),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("--ae")));
  mo.modalities = {"wrench", "no_such_sensor"};
  EXPECT_THAT(TrainMdf(mo), StatusIs(absl::StatusCode::kNotFound,
                                     HasSubstr("obs/no_such_sensor")));
  mo.modalities = {"wrench", "action", "proprio", "reward"};
  mo.policy_window_fraction = 0.5;
  mo.policy_dropout_fraction = 0.2;
  mo.policy_dropout_modalities = {"action"};
  EXPECT_THAT(TrainMdf(mo), StatusIs(absl::StatusCode::kInvalidArgument,
                                     HasSubstr("'action' is the action")));
  mo.policy_dropout_modalities = {"pcd_full"};
  EXPECT_THAT(TrainMdf(mo), StatusIs(absl::StatusCode::kInvalidArgument,
                                     HasSubstr("not a modality")));
  mo.policy_dropout_modalities.clear();
  mo.policy_noise_modalities = {"action"};
  EXPECT_THAT(TrainMdf(mo),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       HasSubstr("--policy_noise_modalities: 'action'")));
  mo.policy_noise_modalities = {"wrench"};
  mo.policy_noise_max_level = 1000;
  EXPECT_THAT(TrainMdf(mo),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       HasSubstr("--policy_noise_max_level: must be in [0, "
                                 "999], got 1000")));
  mo.policy_noise_modalities.clear();
  mo.policy_noise_max_level = 0;
  mo.data_path =
      ::testing::TempDir() + "/" + std::to_string(::getpid()) + "_missing.h5";
  EXPECT_THAT(TrainMdf(mo), StatusIs(absl::StatusCode::kNotFound));
  AeOptions ae = Ae("err_ae.safetensors");
  ae.modalities = {"wrench"};
  EXPECT_THAT(TrainAutoencoder(ae), StatusIs(absl::StatusCode::kInvalidArgument,
                                             HasSubstr("[L, N, 3]")));
  // A model file is not an autoencoder file.
  const AeOptions ae_ok = Ae("err_ok_ae.safetensors");
  ASSERT_THAT(TrainAutoencoder(ae_ok), IsOk());
  const MdfOptions ok = Mdf(ae_ok.out_path, "err_ok.safetensors");
  ASSERT_THAT(TrainMdf(ok), IsOk());
  mo = Mdf(ok.out_path, "err2.safetensors");
  EXPECT_THAT(TrainMdf(mo), StatusIs(absl::StatusCode::kInvalidArgument,
                                     HasSubstr("mdf_train ae")));
}

TEST_F(TrainerTest, ExtractedAutoencoderEqualsTheOneTheModelWasTrainedWith) {
  const AeOptions ae = Ae("extract_src_ae.safetensors");
  ASSERT_THAT(TrainAutoencoder(ae), IsOk());
  const MdfOptions first = Mdf(ae.out_path, "extract_first.safetensors");
  ASSERT_THAT(TrainMdf(first), IsOk());
  const std::string extracted =
      ::testing::TempDir() + "/" + std::to_string(::getpid()) + "_extracted_ae";
  ASSERT_THAT(ExtractAutoencoder(first.out_path, extracted), IsOk());

  // Same tensors, bit for bit, as the stage-1 file.
  auto read = [](const std::string& path) {
    auto bytes = ReadFileBytes(path);
    EXPECT_THAT(bytes, IsOk());
    auto c = ParseSafetensors(*bytes);
    EXPECT_THAT(c, IsOk());
    return *std::move(c);
  };
  const SafetensorsContents original = read(ae.out_path);
  const SafetensorsContents copy = read(extracted);
  ASSERT_EQ(copy.tensors.size(), original.tensors.size());
  for (const auto& [name, t] : original.tensors) {
    ASSERT_TRUE(copy.tensors.contains(name)) << name;
    EXPECT_EQ(copy.tensors.at(name).shape, t.shape) << name;
    EXPECT_EQ(copy.tensors.at(name).data, t.data) << name;
  }
  const auto config = nlohmann::json::parse(copy.metadata.at("config"));
  EXPECT_EQ(config.at("provenance").at("steps"), 3);
  EXPECT_EQ(config.at("provenance").at("extracted_from"), first.out_path);

  // A second MDF trained on it encodes clouds exactly as the first.
  const MdfOptions second = Mdf(extracted, "extract_second.safetensors");
  ASSERT_THAT(TrainMdf(second), IsOk());
  auto a = Model::Load(first.out_path);
  auto b = Model::Load(second.out_path);
  ASSERT_THAT(a, IsOk());
  ASSERT_THAT(b, IsOk());
  for (int m : {0, 1}) {
    EXPECT_EQ((*a)->config().modalities[m].cloud_center,
              (*b)->config().modalities[m].cloud_center);
    EXPECT_EQ((*a)->config().modalities[m].mean,
              (*b)->config().modalities[m].mean);
  }
}

TEST_F(TrainerTest, FineTuningStartsFromTheInitModelAndKeepsItsNormalization) {
  const AeOptions ae = Ae("init_ae.safetensors");
  ASSERT_THAT(TrainAutoencoder(ae), IsOk());
  const MdfOptions first = Mdf(ae.out_path, "init_first.safetensors");
  ASSERT_THAT(TrainMdf(first), IsOk());
  auto read = [](const std::string& path) {
    auto bytes = ReadFileBytes(path);
    EXPECT_THAT(bytes, IsOk());
    auto c = ParseSafetensors(*bytes);
    EXPECT_THAT(c, IsOk());
    return *std::move(c);
  };

  // No step: the exported weights are the init model's, bit for bit.
  MdfOptions zero = Mdf("", "init_zero.safetensors");
  zero.init_path = first.out_path;
  zero.optim.steps = 0;
  zero.optim.checkpoint_every = 0;
  ASSERT_THAT(TrainMdf(zero), IsOk());
  const SafetensorsContents original = read(first.out_path);
  const SafetensorsContents copy = read(zero.out_path);
  ASSERT_EQ(copy.tensors.size(), original.tensors.size());
  for (const auto& [name, t] : original.tensors) {
    ASSERT_TRUE(copy.tensors.contains(name)) << name;
    EXPECT_EQ(copy.tensors.at(name).data, t.data) << name;
  }

  // On another data set: weights move, normalization stays the init's.
  const std::string other = ::testing::TempDir() + "/" +
                            std::to_string(::getpid()) + "_init_other.h5";
  ASSERT_THAT(WriteSynthDataset(other, SmallSynth(/*seed=*/2)), IsOk());
  MdfOptions tuned = Mdf("", "init_tuned.safetensors");
  tuned.data_path = other;
  tuned.init_path = first.out_path;
  tuned.optim.steps = 3;
  auto report = TrainMdf(tuned);
  ASSERT_THAT(report, IsOk());
  EXPECT_TRUE(std::isfinite(report->valid_loss));
  auto a = Model::Load(first.out_path);
  auto b = Model::Load(tuned.out_path);
  ASSERT_THAT(a, IsOk());
  ASSERT_THAT(b, IsOk());
  for (int m = 0; m < (*a)->config().num_modalities(); ++m) {
    EXPECT_EQ((*b)->config().modalities[m].mean,
              (*a)->config().modalities[m].mean);
    EXPECT_EQ((*b)->config().modalities[m].std,
              (*a)->config().modalities[m].std);
  }
  EXPECT_NE(read(tuned.out_path).tensors.at("mdf.out_proj.weight").data,
            original.tensors.at("mdf.out_proj.weight").data);

  // Asked to, one modality's normalization follows the new data; the rest
  // stay the init's.
  MdfOptions restat = tuned;
  restat.out_path = ::testing::TempDir() + "/init_restat.safetensors";
  restat.restat_modalities = {"wrench"};
  ASSERT_THAT(TrainMdf(restat), IsOk());
  auto c = Model::Load(restat.out_path);
  ASSERT_THAT(c, IsOk());
  for (int m = 0; m < (*a)->config().num_modalities(); ++m) {
    const ModalityConfig& before = (*a)->config().modalities[m];
    const ModalityConfig& after = (*c)->config().modalities[m];
    if (before.name == "wrench") {
      EXPECT_NE(after.std, before.std);
    } else {
      EXPECT_EQ(after.mean, before.mean) << before.name;
      EXPECT_EQ(after.std, before.std) << before.name;
    }
  }
  restat.restat_modalities = {"torque"};
  EXPECT_EQ(TrainMdf(restat).status().code(),
            absl::StatusCode::kInvalidArgument);
  restat.init_path.clear();
  restat.restat_modalities = {"wrench"};
  EXPECT_EQ(TrainMdf(restat).status().code(),
            absl::StatusCode::kInvalidArgument);
  const nlohmann::json& prov = (*b)->config().provenance;
  EXPECT_EQ(prov.at("steps"), 3);
  EXPECT_EQ(prov.at("data"), other);
  EXPECT_EQ(prov.at("init_from").at("path"), first.out_path);
  EXPECT_EQ(prov.at("init_from").at("provenance").at("steps"), 6);
  EXPECT_EQ(prov.at("ae_provenance").at("steps"), 3);
}

TEST_F(TrainerTest, FineTuningRejectsAnotherArchitecture) {
  MdfOptions first = Mdf("", "init_err_first.safetensors");
  first.modalities = {"wrench", "action", "proprio", "reward"};
  ASSERT_THAT(TrainMdf(first), IsOk());
  MdfOptions mo = Mdf("", "init_err.safetensors");
  mo.modalities = first.modalities;
  mo.init_path = first.out_path;
  mo.transformer.d_model = 32;
  EXPECT_THAT(TrainMdf(mo), StatusIs(absl::StatusCode::kInvalidArgument,
                                     HasSubstr("d_model 16")));
  mo.transformer.d_model = 16;
  mo.modalities = {"wrench", "action", "proprio"};
  EXPECT_THAT(TrainMdf(mo), StatusIs(absl::StatusCode::kInvalidArgument,
                                     HasSubstr("modalities")));
  mo.modalities = first.modalities;
  mo.ae_path = first.out_path;
  EXPECT_THAT(TrainMdf(mo), StatusIs(absl::StatusCode::kInvalidArgument,
                                     HasSubstr("drop --ae")));
  mo.ae_path.clear();
  mo.init_path += "_missing";
  EXPECT_THAT(TrainMdf(mo), StatusIs(absl::StatusCode::kNotFound));
}

TEST_F(TrainerTest, ExtractAutoencoderRejectsFilesWithoutOne) {
  const AeOptions ae = Ae("extract_err_ae.safetensors");
  ASSERT_THAT(TrainAutoencoder(ae), IsOk());
  const std::string out = ::testing::TempDir() + "/" +
                          std::to_string(::getpid()) + "_extract_err_out";
  EXPECT_THAT(ExtractAutoencoder(ae.out_path, out),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       HasSubstr("not an MDF model file")));
  MdfOptions mo = Mdf("", "extract_err_nopcd.safetensors");
  mo.modalities = {"wrench", "action", "proprio", "reward"};
  ASSERT_THAT(TrainMdf(mo), IsOk());
  EXPECT_THAT(ExtractAutoencoder(mo.out_path, out),
              StatusIs(absl::StatusCode::kFailedPrecondition,
                       HasSubstr("no point-cloud modality")));
  EXPECT_THAT(ExtractAutoencoder(out + "_missing", out),
              StatusIs(absl::StatusCode::kNotFound));
}

// The synthetic episodes of data_ with their env config passed through
// `edit` (e.g. to record what the simulator's env config records).
std::string DatasetWithEnv(const std::string& name,
                           const std::function<void(nlohmann::json&)>& edit) {
  const std::string path =
      ::testing::TempDir() + "/" + std::to_string(::getpid()) + "_" + name;
  const SynthOptions so = SmallSynth(/*seed=*/1);
  nlohmann::json env = SynthEnvJson(so);
  edit(env);
  auto writer =
      H5DatasetWriter::Create(path, env.dump(), SynthModalitiesJson(so).dump());
  EXPECT_THAT(writer, IsOk());
  std::vector<std::string> train, valid;
  for (int i = 0; i < so.num_episodes; ++i) {
    const Episode ep = GenerateSynthEpisode(so, i);
    EXPECT_THAT((*writer)->WriteEpisode(ep), IsOk());
    (i < 4 ? train : valid).push_back(ep.name);
  }
  EXPECT_THAT((*writer)->Close(train, valid), IsOk());
  return path;
}

// A dataset whose env config records the camera preprocessing (as the
// simulator's does).
std::string DatasetWithPreprocessing(
    const std::string& name, const pointcloud::PreprocessParams& params) {
  return DatasetWithEnv(
      name, [&params](nlohmann::json& env) { env["preprocessing"] = params; });
}

TEST_F(TrainerTest, DatasetCameraPreprocessingIsCopiedIntoTheModelFile) {
  pointcloud::PreprocessParams params;
  params.crop_min = {0.3f, -0.2f, 0.01f};
  params.crop_max = {0.7f, 0.2f, 0.4f};
  params.voxel_size = 0.005f;
  params.num_points = 256;
  params.seed = 9;
  const AeOptions ae = Ae("pre_ae.safetensors");
  ASSERT_THAT(TrainAutoencoder(ae), IsOk());
  MdfOptions mo = Mdf(ae.out_path, "pre.safetensors");
  mo.data_path = DatasetWithPreprocessing("pre.h5", params);
  mo.optim.steps = 2;
  ASSERT_THAT(TrainMdf(mo), IsOk());
  auto model = Model::Load(mo.out_path);
  ASSERT_THAT(model, IsOk());
  const ModelConfig& c = (*model)->config();
  ASSERT_EQ(c.modalities[0].name, "pcd_partial");
  ASSERT_TRUE(c.modalities[0].preprocessing.has_value());
  EXPECT_TRUE(*c.modalities[0].preprocessing == params);
  EXPECT_FALSE(c.modalities[1].preprocessing.has_value());  // pcd_full

  // Parameters for another point count than the clouds: a clear error.
  params.num_points = 512;
  mo.data_path = DatasetWithPreprocessing("pre_bad.h5", params);
  mo.out_path += ".bad";
  EXPECT_THAT(TrainMdf(mo),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       HasSubstr("env.preprocessing.num_points")));
}

TEST_F(TrainerTest, DatasetPrivilegedModalitiesAreMarkedInTheModelFile) {
  const AeOptions ae = Ae("priv_ae.safetensors");
  ASSERT_THAT(TrainAutoencoder(ae), IsOk());
  MdfOptions mo = Mdf(ae.out_path, "priv.safetensors");
  mo.data_path = DatasetWithEnv("priv.h5", [](nlohmann::json& env) {
    env["privileged_modalities"] = {"pcd_full", "reward"};
  });
  mo.optim.steps = 2;
  ASSERT_THAT(TrainMdf(mo), IsOk());
  auto model = Model::Load(mo.out_path);
  ASSERT_THAT(model, IsOk());
  for (const ModalityConfig& m : (*model)->config().modalities) {
    EXPECT_EQ(m.privileged, m.name == "pcd_full" || m.name == "reward")
        << m.name;
  }

  mo.data_path = DatasetWithEnv("priv_bad.h5", [](nlohmann::json& env) {
    env["privileged_modalities"] = "reward";
  });
  mo.out_path += ".bad";
  EXPECT_THAT(TrainMdf(mo),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       HasSubstr("privileged_modalities must be an array")));
}

}  // namespace
}  // namespace mdf::train
