// Named tensors in a file of the safetensors layout (internal; includes
// LibTorch), read and written by this code alone, so the same file loads in
// every LibTorch version:
//
//   bytes 0..7   N, the header's length, unsigned 64-bit little-endian
//   bytes 8..    N bytes of JSON: {"<name>": {"dtype": "F32", "shape": [2, 3],
//                "data_offsets": [begin, end]}, ..., "__metadata__": {"key":
//                "value", ...}}, padded with spaces to a multiple of 8
//   then         the data: each tensor's values, row-major, little-endian,
//                at [begin, end) counted from the end of the header
//
// dtypes: F32, F16, BF16, I64. Reading checks everything a damaged or foreign
// file can get wrong: lengths, JSON syntax, dtypes, shapes, that every
// tensor's byte span matches its dtype and shape, that the spans tile the data
// exactly (no overlap, hole or trailing bytes) and that the file is complete;
// the error (DataLoss) names the file and the tensor.
#pragma once

#include <map>
#include <string>

#include <torch/torch.h>

#include "tandem/common/status.h"
#include "tandem/mvs/mvs_options.h"

namespace tandem::mvs::internal {

struct TensorFile {
  std::map<std::string, torch::Tensor> tensors;  // CPU; F32, F16, BF16 or I64
  std::map<std::string, std::string> metadata;   // "__metadata__" (string values)
};

/// Writes the tensors in their dtypes, sorted by name. Writes to a temporary
/// file beside `path` and renames it, so an interrupted write never leaves a
/// partial file under `path`.
Status WriteTensorFile(const std::string& path, const TensorFile& file);
/// Reads and validates a file.
StatusOr<TensorFile> ReadTensorFile(const std::string& path);

/// The architecture fields of options as metadata (planes_per_stage,
/// interval_ratios, num_views, view_aggregation), and back: `options` keeps
/// its other fields; errors name the key.
std::map<std::string, std::string> ArchitectureMetadata(const MvsOptions& options);
Status ParseArchitectureMetadata(const std::map<std::string, std::string>& metadata, MvsOptions* options);
/// Ok if the architectures agree, else InvalidArgument naming the field.
Status SameArchitecture(const MvsOptions& file, const MvsOptions& expected);

}  // namespace tandem::mvs::internal
