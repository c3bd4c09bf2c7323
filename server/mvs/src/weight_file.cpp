#include "tandem/mvs/weight_file.h"

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <sstream>

#include "tandem/mvs/internal/network.h"
#include "tandem/mvs/internal/tensor_file.h"

namespace tandem::mvs {
namespace internal {
namespace {

std::string Number(double v) {
  char buf[32];
  std::snprintf(buf, sizeof(buf), "%.17g", v);
  return buf;
}

template <typename T, size_t N>
std::string List(const std::array<T, N>& values) {
  std::string s;
  for (size_t i = 0; i < N; ++i) s += (i ? "," : "") + Number(double(values[i]));
  return s;
}

StatusOr<std::vector<double>> ParseList(const std::string& key, const std::string& text) {
  std::vector<double> out;
  std::stringstream in(text);
  std::string item;
  while (std::getline(in, item, ',')) {
    char* end = nullptr;
    const double v = std::strtod(item.c_str(), &end);
    if (item.empty() || *end != '\0' || !std::isfinite(v)) {
      return DataLoss("metadata \"" + key + "\" = \"" + text + "\" is not a list of numbers");
    }
    out.push_back(v);
  }
  return out;
}

}  // namespace

std::map<std::string, std::string> ArchitectureMetadata(const MvsOptions& o) {
  return {{"planes_per_stage", List(o.planes_per_stage)},
          {"interval_ratios", List(o.interval_ratios)},
          {"num_views", std::to_string(o.num_views)},
          {"view_aggregation", o.view_aggregation ? "true" : "false"}};
}

Status ParseArchitectureMetadata(const std::map<std::string, std::string>& metadata, MvsOptions* options) {
  auto get = [&](const std::string& key) -> StatusOr<std::string> {
    auto it = metadata.find(key);
    if (it == metadata.end()) return DataLoss("metadata has no \"" + key + "\"");
    return it->second;
  };
  TANDEM_ASSIGN_OR_RETURN(const std::string planes_text, get("planes_per_stage"));
  TANDEM_ASSIGN_OR_RETURN(const std::vector<double> planes, ParseList("planes_per_stage", planes_text));
  TANDEM_ASSIGN_OR_RETURN(const std::string ratios_text, get("interval_ratios"));
  TANDEM_ASSIGN_OR_RETURN(const std::vector<double> ratios, ParseList("interval_ratios", ratios_text));
  if (planes.size() != size_t(kNumStages) || ratios.size() != size_t(kNumStages)) {
    return DataLoss("metadata planes_per_stage / interval_ratios need " + std::to_string(kNumStages) + " values");
  }
  for (int s = 0; s < kNumStages; ++s) {
    if (planes[size_t(s)] != std::floor(planes[size_t(s)]) || planes[size_t(s)] < 1 || planes[size_t(s)] > 4096) {
      return DataLoss("metadata planes_per_stage = \"" + planes_text + "\" holds a non-integer");
    }
    options->planes_per_stage[size_t(s)] = int(planes[size_t(s)]);
    options->interval_ratios[size_t(s)] = ratios[size_t(s)];
  }
  TANDEM_ASSIGN_OR_RETURN(const std::string views, get("num_views"));
  char* end = nullptr;
  const long n = std::strtol(views.c_str(), &end, 10);
  if (views.empty() || *end != '\0' || n < 2 || n > 1000) return DataLoss("metadata num_views = \"" + views + "\"");
  options->num_views = int(n);
  TANDEM_ASSIGN_OR_RETURN(const std::string aggregation, get("view_aggregation"));
  if (aggregation != "true" && aggregation != "false") {
    return DataLoss("metadata view_aggregation = \"" + aggregation + "\" (true or false)");
  }
  options->view_aggregation = aggregation == "true";
  if (Status s = options->Validate(); !s.ok()) return DataLoss("metadata: " + s.message());
  return Status::Ok();
}

Status SameArchitecture(const MvsOptions& file, const MvsOptions& expected) {
  if (file.planes_per_stage != expected.planes_per_stage) {
    return InvalidArgument("planes_per_stage: the weights are for " + List(file.planes_per_stage) +
                           ", the options ask for " + List(expected.planes_per_stage));
  }
  if (file.interval_ratios != expected.interval_ratios) {
    return InvalidArgument("interval_ratios: the weights are for " + List(file.interval_ratios) +
                           ", the options ask for " + List(expected.interval_ratios));
  }
  if (file.view_aggregation != expected.view_aggregation) {
    return InvalidArgument(std::string("view_aggregation: the weights are for ") +
                           (file.view_aggregation ? "on" : "off") + ", the options ask for " +
                           (expected.view_aggregation ? "on" : "off"));
  }
  return Status::Ok();
}

}  // namespace internal

namespace {

const char* kReservedKeys[] = {"format",    "format_version",   "planes_per_stage", "interval_ratios",
                               "num_views", "view_aggregation", "batch_norm",       "storage"};

// The weights must fit the network of `options`: LoadWeights into a fresh one.
Status CheckFit(const MvsWeights::Impl& weights, const MvsOptions& options, const std::string& what) {
  MvsOptions cpu = options;
  cpu.device = "cpu";
  cpu.precision = MvsPrecision::kFloat32;
  try {
    internal::CvaMvsNetModule module(cpu);
    if (Status s = internal::LoadWeights(module, weights); !s.ok()) {
      return InvalidArgument(what + ": " + s.message());
    }
  } catch (const std::exception& e) {
    return Internal(what + ": checking the weights failed: " + e.what());
  }
  return Status::Ok();
}

}  // namespace

Status SaveWeightFile(const std::string& path, const MvsWeights& weights, const MvsOptions& options,
                      WeightStorage storage, const std::map<std::string, std::string>& extra_metadata) {
  TANDEM_RETURN_IF_ERROR(options.Validate());
  TANDEM_RETURN_IF_ERROR(CheckFit(weights.impl(), options, "not saving " + path));
  internal::TensorFile file;
  for (const auto& [key, value] : extra_metadata) {
    for (const char* reserved : kReservedKeys) {
      if (key == reserved) return InvalidArgument("extra metadata may not set the reserved key \"" + key + "\"");
    }
    file.metadata[key] = value;
  }
  file.metadata.merge(internal::ArchitectureMetadata(options));
  file.metadata["format"] = kWeightFileFormat;
  file.metadata["format_version"] = std::to_string(kWeightFileVersion);
  file.metadata["storage"] = storage == WeightStorage::kFloat16 ? "fp16" : "fp32";
  bool separate = false;
  for (const auto& [name, t] : weights.impl().tensors) separate |= name.find(".bn.") != std::string::npos;
  file.metadata["batch_norm"] = separate ? "separate" : "folded";
  torch::NoGradGuard no_grad;
  for (const auto& [name, t] : weights.impl().tensors) {
    torch::Tensor value = t.detach().to(torch::kCPU, torch::kFloat32);
    if (!torch::isfinite(value).all().item<bool>()) {
      return InvalidArgument("not saving " + path + ": tensor '" + name + "' holds non-finite values");
    }
    if (storage == WeightStorage::kFloat16) {
      const double largest = value.numel() ? value.abs().max().item<double>() : 0.0;
      if (largest > 65504.0) {
        return InvalidArgument("not saving " + path + ": tensor '" + name + "' holds " + std::to_string(largest) +
                               ", beyond float16's range (store it as float32)");
      }
      value = value.to(torch::kFloat16);
    }
    file.tensors[name] = value;
  }
  return internal::WriteTensorFile(path, file);
}

StatusOr<WeightFile> LoadWeightFile(const std::string& path) {
  TANDEM_ASSIGN_OR_RETURN(internal::TensorFile file, internal::ReadTensorFile(path));
  auto meta = [&file](const std::string& key) {
    auto it = file.metadata.find(key);
    return it == file.metadata.end() ? std::string() : it->second;
  };
  if (meta("format") != kWeightFileFormat) {
    return DataLoss(path + ": metadata format is \"" + meta("format") + "\", not \"" + kWeightFileFormat +
                    "\" (not a CVA-MVSNet weight file; a training checkpoint?)");
  }
  const std::string version = meta("format_version");
  if (version != std::to_string(kWeightFileVersion)) {
    return DataLoss(path + ": format_version \"" + version + "\"; this build reads version " +
                    std::to_string(kWeightFileVersion));
  }
  WeightFile out;
  if (Status s = internal::ParseArchitectureMetadata(file.metadata, &out.options); !s.ok()) {
    return DataLoss(path + ": " + s.message());
  }
  const std::string storage = meta("storage");
  if (storage != "fp32" && storage != "fp16") return DataLoss(path + ": metadata storage \"" + storage + "\"");
  out.storage = storage == "fp16" ? WeightStorage::kFloat16 : WeightStorage::kFloat32;
  const torch::ScalarType stored = storage == "fp16" ? torch::kFloat16 : torch::kFloat32;
  auto weights = std::make_shared<MvsWeights::Impl>();
  for (auto& [name, t] : file.tensors) {
    if (t.scalar_type() != stored) {
      return DataLoss(path + ": tensor '" + name + "' is stored as " + std::string(c10::toString(t.scalar_type())) +
                      " in a file of storage " + storage);
    }
    weights->tensors[name] = t.to(torch::kFloat32);
  }
  TANDEM_RETURN_IF_ERROR(CheckFit(*weights, out.options, path));
  out.weights = MvsWeights(std::move(weights));
  out.metadata = std::move(file.metadata);
  return out;
}

StatusOr<WeightFile> LoadWeightFile(const std::string& path, const MvsOptions& expected) {
  TANDEM_ASSIGN_OR_RETURN(WeightFile file, LoadWeightFile(path));
  if (Status s = internal::SameArchitecture(file.options, expected); !s.ok()) {
    return InvalidArgument(path + ": " + s.message());
  }
  return file;
}

}  // namespace tandem::mvs
