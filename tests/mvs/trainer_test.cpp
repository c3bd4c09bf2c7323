// Training on the CPU at a tiny size: rendered windows, the loss falls,
// checkpoints resume exactly, and the exported weights run for inference.
#include <cmath>
#include <cstring>
#include <fstream>

#include <gtest/gtest.h>

#include "tandem/mvs/cva_mvsnet.h"
#include "tandem/mvs/mvs_device.h"
#include "tandem/mvs/trainer.h"
#include "tandem/mvs/training_data.h"
#include "tandem/mvs/weight_file.h"
#include "test_utils.h"

namespace tandem::mvs {
namespace {

TrainingOptions TinyOptions(const std::string& device = "cpu") {
  TrainingOptions o;
  o.model.planes_per_stage = {8, 4, 4};
  o.model.num_views = 3;
  o.model.device = device;
  o.data.width = 64;
  o.data.height = 64;
  o.data.num_views = 3;
  o.data.trajectory_frames = 120;
  o.planned_steps = 30;
  o.validation_windows = 1;
  o.prefetch_windows = 0;
  return o;
}

double MaxDifference(const MvsWeights& a, const MvsWeights& b, const std::string& device) {
  // Compare through a network's depth: equal weights give equal depth.
  MvsOptions o = TinyOptions().model;
  o.device = device;
  auto na = CvaMvsNet::Create(o, a);
  auto nb = CvaMvsNet::Create(o, b);
  EXPECT_TRUE(na.ok() && nb.ok());
  TrainingWindowSource source(TinyOptions().data, 99);
  auto w = source.Window(0);
  EXPECT_TRUE(w.ok());
  auto da = (*na)->Predict(w->window);
  auto db = (*nb)->Predict(w->window);
  EXPECT_TRUE(da.ok() && db.ok());
  double d = 0.0;
  for (size_t i = 0; i < da->depth.size(); ++i) {
    d = std::max(d, double(std::abs(da->depth.data()[i] - db->depth.data()[i])));
  }
  return d;
}

TEST(MvsTrainingDataTest, WindowsAreDeterministicKeyframeWindows) {
  TrainingDataOptions o = TinyOptions().data;
  o.num_views = 5;
  TrainingWindowSource a(o, 5), b(o, 5), other(o, 6);
  auto w0 = a.Window(3);
  auto w1 = b.Window(3);
  auto w2 = other.Window(3);
  ASSERT_TRUE(w0.ok() && w1.ok() && w2.ok()) << w0.status().ToString();
  EXPECT_EQ(w0->window.images.size(), 5u);
  auto same_image = [](const ImageRgb& x, const ImageRgb& y) {
    return x.size() == y.size() && std::memcmp(x.data(), y.data(), x.size() * sizeof(Rgb8)) == 0;
  };
  EXPECT_TRUE(same_image(w0->window.images[2], w1->window.images[2]));
  EXPECT_TRUE(same_image(w0->window.images[4], w1->window.images[4]));
  EXPECT_FALSE(same_image(w0->window.images[4], w2->window.images[4]));
  EXPECT_EQ(w0->depth.pixels(), w1->depth.pixels());
  EXPECT_NE(w0->scene_seed, w2->scene_seed);
  EXPECT_EQ(w0->window.ResolvedReference(), 3);
  EXPECT_TRUE(ValidateWindow(w0->window, [] {
                MvsOptions m;
                m.num_views = 5;
                return m;
              }())
                  .ok());
  // Keyframes are a baseline apart (or turned), in trajectory order.
  for (int v = 1; v < 5; ++v) {
    const double moved =
        (w0->window.T_world_cam[size_t(v)].translation() - w0->window.T_world_cam[size_t(v - 1)].translation()).norm();
    EXPECT_GT(moved, 0.005) << v;
  }
  // The range covers the reference's ground truth.
  double max_gt = 0.0;
  size_t valid = 0;
  for (float d : w0->depth.pixels()) {
    max_gt = std::max(max_gt, double(d));
    valid += d > 0.0f;
  }
  EXPECT_GT(valid, w0->depth.size() / 2);
  EXPECT_GT(w0->window.depth_max_m, 1.19 * max_gt);
  EXPECT_DOUBLE_EQ(w0->window.depth_min_m, 0.01);
}

TEST(MvsTrainerTest, LossFallsOnRepeatedWindows) {
  TrainingOptions o = TinyOptions();
  o.repeat_windows = 2;
  auto trainer = Trainer::Create(o, testing::MakeTempDir("mvs-train-loss"));
  ASSERT_TRUE(trainer.ok()) << trainer.status().ToString();
  auto before = (*trainer)->Validate();
  ASSERT_TRUE(before.ok()) << before.status().ToString();
  double first = 0.0, last = 0.0;
  for (int i = 0; i < o.planned_steps; ++i) {
    auto r = (*trainer)->Step();
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    EXPECT_NEAR(r->learning_rate, 0.004 * (1.0 - 0.99 * i / 30.0), 1e-9);
    if (i < 5) first += r->loss / 5;
    if (i >= o.planned_steps - 5) last += r->loss / 5;
  }
  std::printf("training loss: first 5 steps %.4f, last 5 steps %.4f\n", first, last);
  EXPECT_LT(last, 0.5 * first);
  EXPECT_EQ((*trainer)->step(), 30);
  auto after = (*trainer)->Validate();
  ASSERT_TRUE(after.ok());
  EXPECT_EQ(after->windows, 1);
  EXPECT_GE(after->a1, 0.0);
  EXPECT_LE(after->a1, 1.0);
}

TEST(MvsTrainerTest, ResumedTrainingContinuesExactly) {
  TrainingOptions o = TinyOptions();
  o.planned_steps = 6;
  auto straight = Trainer::Create(o, testing::MakeTempDir("mvs-train-straight"));
  ASSERT_TRUE(straight.ok()) << straight.status().ToString();
  for (int i = 0; i < 6; ++i) ASSERT_TRUE((*straight)->Step().ok());

  const std::string dir = testing::MakeTempDir("mvs-train-resume");
  {
    auto first = Trainer::Create(o, dir);
    ASSERT_TRUE(first.ok());
    EXPECT_FALSE((*first)->resumed());
    for (int i = 0; i < 3; ++i) ASSERT_TRUE((*first)->Step().ok());
    ASSERT_TRUE((*first)->SaveCheckpoint().ok());
  }
  auto second = Trainer::Create(o, dir);
  ASSERT_TRUE(second.ok()) << second.status().ToString();
  EXPECT_TRUE((*second)->resumed());
  EXPECT_EQ((*second)->step(), 3);
  for (int i = 0; i < 3; ++i) ASSERT_TRUE((*second)->Step().ok());
  EXPECT_EQ(MaxDifference((*straight)->weights(), (*second)->weights(), "cpu"), 0.0);

  // A resume with other settings says which.
  TrainingOptions changed = o;
  changed.planned_steps = 7;
  auto wrong = Trainer::Create(changed, dir);
  ASSERT_FALSE(wrong.ok());
  EXPECT_EQ(wrong.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(wrong.status().message().find("planned_steps"), std::string::npos) << wrong.status().message();
  changed = o;
  changed.data_seed = 2;
  EXPECT_NE(Trainer::Create(changed, dir).status().message().find("data_seed"), std::string::npos);

  // A damaged checkpoint is an error, not a silent new run.
  std::ofstream(dir + "/" + kCheckpointFileName, std::ios::binary | std::ios::trunc) << "garbage";
  EXPECT_EQ(Trainer::Create(o, dir).status().code(), StatusCode::kDataLoss);
}

TEST(MvsTrainerTest, ExportedWeightsRunForInference) {
  TrainingOptions o = TinyOptions();
  o.planned_steps = 2;
  const std::string dir = testing::MakeTempDir("mvs-train-export");
  auto trainer = Trainer::Create(o, dir);
  ASSERT_TRUE(trainer.ok());
  for (int i = 0; i < 2; ++i) ASSERT_TRUE((*trainer)->Step().ok());
  for (WeightStorage storage : {WeightStorage::kFloat32, WeightStorage::kFloat16}) {
    const std::string path = dir + "/exported.safetensors";
    ASSERT_TRUE((*trainer)->ExportWeights(path, storage).ok());
    auto file = LoadWeightFile(path, o.model);
    ASSERT_TRUE(file.ok()) << file.status().ToString();
    EXPECT_EQ(file->metadata.at("batch_norm"), "folded");
    EXPECT_EQ(file->metadata.at("training_step"), "2");
    // Folding changes nothing but rounding: the exported network predicts
    // what the trainer's network (eval mode) predicts.
    const double d = MaxDifference((*trainer)->weights(), file->weights, "cpu");
    EXPECT_LT(d, storage == WeightStorage::kFloat32 ? 1e-3 : 0.05) << "storage " << int(storage);
  }
  // A checkpoint is not a weight file.
  ASSERT_TRUE((*trainer)->SaveCheckpoint().ok());
  auto not_weights = LoadWeightFile(dir + "/" + kCheckpointFileName);
  EXPECT_EQ(not_weights.status().code(), StatusCode::kDataLoss);
}

TEST(MvsTrainerTest, OptionErrorsNameTheField) {
  TrainingOptions o = TinyOptions();
  o.data.num_views = 4;
  EXPECT_NE(o.Validate().message().find("num_views"), std::string::npos);
  o = TinyOptions();
  o.data.width = 70;
  EXPECT_NE(o.Validate().message().find("width"), std::string::npos);
  o = TinyOptions();
  o.final_learning_rate_fraction = 0.0;
  EXPECT_NE(o.Validate().message().find("final_learning_rate_fraction"), std::string::npos);
}

TEST(MvsTrainerTest, TrainsOnCuda) {
  if (CudaDeviceCount() == 0) GTEST_SKIP() << "no CUDA device (LibTorch " << TorchVersion() << ")";
  TrainingOptions o = TinyOptions("cuda");
  o.repeat_windows = 2;
  auto trainer = Trainer::Create(o, testing::MakeTempDir("mvs-train-cuda"));
  ASSERT_TRUE(trainer.ok()) << trainer.status().ToString();
  double first = 0.0, last = 0.0;
  for (int i = 0; i < o.planned_steps; ++i) {
    auto r = (*trainer)->Step();
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    if (i < 5) first += r->loss / 5;
    if (i >= o.planned_steps - 5) last += r->loss / 5;
  }
  std::printf("CUDA training loss: first 5 steps %.4f, last 5 steps %.4f\n", first, last);
  EXPECT_LT(last, 0.5 * first);
  ASSERT_TRUE((*trainer)->SaveCheckpoint().ok());
  EXPECT_TRUE((*trainer)->Validate().ok());
}

}  // namespace
}  // namespace tandem::mvs
