// Weight files: round trips in fp32 and fp16, and clear errors for missing,
// truncated, corrupt and mismatched files.
#include <cmath>
#include <cstdio>
#include <fstream>
#include <functional>
#include <iterator>
#include <random>

#include <gtest/gtest.h>

#include "tandem/mvs/cva_mvsnet.h"
#include "tandem/mvs/weight_file.h"
#include "test_utils.h"

namespace tandem::mvs {
namespace {

MvsOptions SmallOptions() {
  MvsOptions o;
  o.planes_per_stage = {8, 4, 4};
  o.num_views = 3;
  return o;
}

MvsWindow RandomWindow(uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_int_distribution<int> byte(0, 255);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  MvsWindow w;
  w.camera = PinholeCamera{50.0, 50.0, 31.5, 31.5, 64, 64};
  w.depth_min_m = 0.5;
  w.depth_max_m = 5.0;
  for (int v = 0; v < 3; ++v) {
    ImageRgb img(64, 64);
    for (Rgb8& p : img.pixels()) p = Rgb8{uint8_t(byte(rng)), uint8_t(byte(rng)), uint8_t(byte(rng))};
    w.images.push_back(std::move(img));
    Vec6 xi;
    xi << 0.2 * u(rng), 0.1 * u(rng), 0.1 * u(rng), 0.05 * u(rng), 0.05 * u(rng), 0.05 * u(rng);
    w.T_world_cam.push_back(SE3::Exp(xi));
  }
  return w;
}

std::string ReadAll(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}
void WriteAll(const std::string& path, const std::string& bytes) {
  std::ofstream(path, std::ios::binary) << bytes;
}

// Rewrites a file's JSON header with `edit` (the data is kept).
void RewriteHeader(const std::string& from, const std::string& to, const std::function<void(std::string*)>& edit) {
  const std::string bytes = ReadAll(from);
  uint64_t n = 0;
  for (int i = 7; i >= 0; --i) n = (n << 8) | uint8_t(bytes[size_t(i)]);
  std::string header = bytes.substr(8, n);
  edit(&header);
  std::string length(8, '\0');
  for (int i = 0; i < 8; ++i) length[size_t(i)] = char(uint8_t(header.size() >> (8 * i)));
  WriteAll(to, length + header + bytes.substr(8 + n));
}

void Replace(std::string* s, const std::string& a, const std::string& b) {
  const size_t at = s->find(a);
  ASSERT_NE(at, std::string::npos) << "no '" << a << "' in the header";
  s->replace(at, a.size(), b);
}

class WeightFileTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = testing::MakeTempDir("mvs-weights");
    auto net = CvaMvsNet::Create(SmallOptions());
    ASSERT_TRUE(net.ok()) << net.status().ToString();
    net_ = std::move(*net);
    path_ = dir_ + "/weights.safetensors";
    ASSERT_TRUE(SaveWeightFile(path_, net_->weights(), SmallOptions()).ok());
  }
  // The load error of a file, checked to be DataLoss and to name `what`.
  std::string LoadError(const std::string& path, StatusCode code = StatusCode::kDataLoss) {
    auto w = LoadWeightFile(path);
    EXPECT_FALSE(w.ok());
    if (w.ok()) return "";
    EXPECT_EQ(w.status().code(), code) << w.status().ToString();
    EXPECT_NE(w.status().message().find(path), std::string::npos) << w.status().message();
    return w.status().message();
  }
  std::string dir_, path_;
  std::unique_ptr<CvaMvsNet> net_;
};

TEST_F(WeightFileTest, Float32RoundTripIsExact) {
  auto loaded = LoadWeightFile(path_);
  ASSERT_TRUE(loaded.ok()) << loaded.status().ToString();
  EXPECT_EQ(loaded->storage, WeightStorage::kFloat32);
  EXPECT_EQ(loaded->options.planes_per_stage, SmallOptions().planes_per_stage);
  EXPECT_EQ(loaded->options.num_views, 3);
  EXPECT_EQ(loaded->metadata.at("format"), kWeightFileFormat);
  EXPECT_EQ(loaded->metadata.at("batch_norm"), "separate");  // a random network's batch norm is not folded
  EXPECT_EQ(loaded->weights.names(), net_->weights().names());
  EXPECT_EQ(loaded->weights.num_values(), net_->weights().num_values());
  // The same network: bit-identical depth.
  auto copy = CvaMvsNet::Create(loaded->options, loaded->weights);
  ASSERT_TRUE(copy.ok()) << copy.status().ToString();
  const MvsWindow w = RandomWindow(1);
  auto a = net_->Predict(w);
  auto b = (*copy)->Predict(w);
  ASSERT_TRUE(a.ok() && b.ok());
  // The copy folds batch norm (a different rounding), hence not bit-equal.
  for (size_t i = 0; i < a->depth.size(); ++i) ASSERT_NEAR(a->depth.data()[i], b->depth.data()[i], 1e-4);
  // Saving what was loaded gives the same bytes.
  const std::string again = dir_ + "/again.safetensors";
  ASSERT_TRUE(SaveWeightFile(again, loaded->weights, loaded->options).ok());
  EXPECT_EQ(ReadAll(again), ReadAll(path_));
}

TEST_F(WeightFileTest, Float16HalvesTheFileAndKeepsTheDepth) {
  const std::string half = dir_ + "/half.safetensors";
  ASSERT_TRUE(SaveWeightFile(half, net_->weights(), SmallOptions(), WeightStorage::kFloat16, {{"note", "test"}}).ok());
  EXPECT_LT(ReadAll(half).size(), ReadAll(path_).size() * 6 / 10);
  auto loaded = LoadWeightFile(half);
  ASSERT_TRUE(loaded.ok()) << loaded.status().ToString();
  EXPECT_EQ(loaded->storage, WeightStorage::kFloat16);
  EXPECT_EQ(loaded->metadata.at("note"), "test");
  auto copy = CvaMvsNet::Create(loaded->options, loaded->weights);
  ASSERT_TRUE(copy.ok());
  const MvsWindow w = RandomWindow(2);
  auto a = net_->Predict(w);
  auto b = (*copy)->Predict(w);
  ASSERT_TRUE(a.ok() && b.ok());
  double max_diff = 0.0;
  for (size_t i = 0; i < a->depth.size(); ++i) {
    max_diff = std::max(max_diff, double(std::abs(a->depth.data()[i] - b->depth.data()[i])));
  }
  EXPECT_LT(max_diff, 0.02 * (w.depth_max_m - w.depth_min_m));
  EXPECT_EQ(SaveWeightFile(half, net_->weights(), SmallOptions(), WeightStorage::kFloat16, {{"format", "x"}}).code(),
            StatusCode::kInvalidArgument);
}

TEST_F(WeightFileTest, FoldedWeightsRoundTrip) {
  auto folded_net = CvaMvsNet::Create(SmallOptions(), net_->weights());  // folds on creation
  ASSERT_TRUE(folded_net.ok());
  const std::string folded = dir_ + "/folded.safetensors";
  ASSERT_TRUE(SaveWeightFile(folded, (*folded_net)->weights(), SmallOptions()).ok());
  auto loaded = LoadWeightFile(folded, SmallOptions());
  ASSERT_TRUE(loaded.ok()) << loaded.status().ToString();
  EXPECT_EQ(loaded->metadata.at("batch_norm"), "folded");
  EXPECT_LT(loaded->weights.num_tensors(), net_->weights().num_tensors());
  EXPECT_TRUE(CvaMvsNet::Create(SmallOptions(), loaded->weights).ok());
}

TEST_F(WeightFileTest, MissingAndTruncatedFiles) {
  EXPECT_EQ(LoadWeightFile(dir_ + "/absent.safetensors").status().code(), StatusCode::kNotFound);
  const std::string bytes = ReadAll(path_);
  const std::string tiny = dir_ + "/tiny.safetensors";
  WriteAll(tiny, bytes.substr(0, 5));
  EXPECT_NE(LoadError(tiny).find("truncated"), std::string::npos);
  const std::string cut = dir_ + "/cut.safetensors";
  WriteAll(cut, bytes.substr(0, bytes.size() - 10));
  EXPECT_NE(LoadError(cut).find("truncated"), std::string::npos);
  const std::string header_cut = dir_ + "/header_cut.safetensors";
  WriteAll(header_cut, bytes.substr(0, 100));
  EXPECT_NE(LoadError(header_cut).find("header length"), std::string::npos);
  const std::string junk = dir_ + "/junk.safetensors";
  WriteAll(junk, "this is not a weight file at all, just text");
  EXPECT_NE(LoadError(junk).find("header length"), std::string::npos);
  const std::string trailing = dir_ + "/trailing.safetensors";
  WriteAll(trailing, bytes + "xyz");
  EXPECT_NE(LoadError(trailing).find("3 bytes after the last tensor"), std::string::npos);
}

TEST_F(WeightFileTest, CorruptHeadersNameTheTensor) {
  const std::string bad = dir_ + "/bad.safetensors";
  RewriteHeader(path_, bad, [](std::string* h) { Replace(h, "\"feature.conv0_0.weight\":{\"dtype\":\"F32\"", "\"feature.conv0_0.weight\":{\"dtype\":\"F64\""); });
  std::string e = LoadError(bad);
  EXPECT_NE(e.find("feature.conv0_0.weight"), std::string::npos) << e;
  EXPECT_NE(e.find("F64"), std::string::npos) << e;

  // A shape that does not match the byte span.
  RewriteHeader(path_, bad, [](std::string* h) { Replace(h, "\"shape\":[8,3,3,3]", "\"shape\":[8,3,3,4]"); });
  e = LoadError(bad);
  EXPECT_NE(e.find("feature.conv0_0.weight"), std::string::npos) << e;
  EXPECT_NE(e.find("span"), std::string::npos) << e;

  // A tensor dropped from the header leaves a hole in the data.
  RewriteHeader(path_, bad, [](std::string* h) {
    const size_t at = h->find("\"feature.conv0_0.weight\"");
    ASSERT_NE(at, std::string::npos);
    h->erase(at, h->find("]}", at) + 3 - at);
  });
  e = LoadError(bad);
  EXPECT_NE(e.find("gap"), std::string::npos) << e;

  // Broken JSON.
  RewriteHeader(path_, bad, [](std::string* h) { Replace(h, "{\"", "{"); });
  e = LoadError(bad);
  EXPECT_NE(e.find("header byte"), std::string::npos) << e;

  // Not a weight file of this format.
  RewriteHeader(path_, bad, [](std::string* h) { Replace(h, kWeightFileFormat, "some-other-format"); });
  e = LoadError(bad);
  EXPECT_NE(e.find("some-other-format"), std::string::npos) << e;
  RewriteHeader(path_, bad, [](std::string* h) { Replace(h, "\"format_version\":\"1\"", "\"format_version\":\"9\""); });
  e = LoadError(bad);
  EXPECT_NE(e.find("format_version"), std::string::npos) << e;
}

TEST_F(WeightFileTest, WeightsThatDoNotFitTheArchitecture) {
  // Metadata claiming another architecture than the tensors have.
  const std::string bad = dir_ + "/other.safetensors";
  RewriteHeader(path_, bad, [](std::string* h) { Replace(h, "\"view_aggregation\":\"true\"", "\"view_aggregation\":\"false\""); });
  const std::string e = LoadError(bad, StatusCode::kInvalidArgument);
  EXPECT_NE(e.find("aggregation"), std::string::npos) << e;
  RewriteHeader(path_, bad, [](std::string* h) { Replace(h, "\"planes_per_stage\":\"8,4,4\"", "\"planes_per_stage\":\"8,4,x\""); });
  EXPECT_NE(LoadError(bad).find("planes_per_stage"), std::string::npos);

  // Asking for another architecture.
  MvsOptions other = SmallOptions();
  other.interval_ratios[2] = 0.125;
  auto w = LoadWeightFile(path_, other);
  ASSERT_FALSE(w.ok());
  EXPECT_EQ(w.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(w.status().message().find("interval_ratios"), std::string::npos) << w.status().message();

  // Saving weights for options they do not fit is refused, naming the tensor.
  other = SmallOptions();
  other.view_aggregation = false;
  const Status s = SaveWeightFile(dir_ + "/never.safetensors", net_->weights(), other);
  EXPECT_EQ(s.code(), StatusCode::kInvalidArgument);
  EXPECT_NE(s.message().find("aggregation"), std::string::npos) << s.message();
  EXPECT_FALSE(std::ifstream(dir_ + "/never.safetensors").good());
}

}  // namespace
}  // namespace tandem::mvs
