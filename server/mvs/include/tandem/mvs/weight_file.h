// CVA-MVSNet weight files: the project's own format, read and written
// without LibTorch's serialisation so one file loads in every LibTorch
// version (Debian's 1.13 and PyTorch 2.x) and on any device.
//
// Layout (that of safetensors, so Python's `safetensors` can read it too):
// an 8-byte little-endian header length, a JSON header mapping each tensor's
// name to {"dtype", "shape", "data_offsets"} plus "__metadata__" (strings),
// then the raw little-endian values. Metadata written here:
//   format            "tandem-cva-mvsnet-weights"
//   format_version    "1"
//   planes_per_stage  "48,4,4"         interval_ratios "1,0.5,0.25"
//   num_views         "7" (trained with; informational)
//   view_aggregation  "true" / "false"
//   batch_norm        "folded" / "separate"
//   storage           "fp32" / "fp16"
// and any extra key/value pairs of the caller (training step, data seed...).
// Values are stored as float32 or float16 (half the size; a value outside
// half's range is an error that names the tensor) and always load as float32.
#pragma once

#include <map>
#include <string>

#include "tandem/common/status.h"
#include "tandem/mvs/cva_mvsnet.h"
#include "tandem/mvs/mvs_options.h"

namespace tandem::mvs {

inline constexpr char kWeightFileFormat[] = "tandem-cva-mvsnet-weights";
inline constexpr int kWeightFileVersion = 1;

enum class WeightStorage { kFloat32, kFloat16 };

/// A loaded weight file.
struct WeightFile {
  MvsWeights weights;  ///< float32
  /// Defaults with the file's architecture (planes_per_stage,
  /// interval_ratios, view_aggregation, num_views); set device and precision
  /// before creating a network.
  MvsOptions options;
  WeightStorage storage = WeightStorage::kFloat32;
  std::map<std::string, std::string> metadata;  ///< the whole "__metadata__"
};

/// Writes `weights` of a network built for `options` (folded or separate
/// batch norm). They are checked against that network first (every tensor
/// present, no extra one, shapes), so a file that would not load is never
/// written; the write is atomic (temporary file + rename).
/// `extra_metadata` may not use the keys listed above.
Status SaveWeightFile(const std::string& path, const MvsWeights& weights, const MvsOptions& options,
                      WeightStorage storage = WeightStorage::kFloat32,
                      const std::map<std::string, std::string>& extra_metadata = {});

/// Reads and validates a weight file: the layout (see internal/tensor_file.h:
/// lengths, JSON, dtypes, shapes, byte spans), the format name and version,
/// the architecture metadata, and that the tensors fit the network of that
/// architecture. Errors: NotFound (no file), DataLoss (damaged or foreign
/// file), InvalidArgument (tensors that do not fit); each names the file and
/// the tensor or field.
StatusOr<WeightFile> LoadWeightFile(const std::string& path);
/// As above, and the file's architecture must equal `expected`'s
/// (planes_per_stage, interval_ratios, view_aggregation); the error names the
/// field that differs.
StatusOr<WeightFile> LoadWeightFile(const std::string& path, const MvsOptions& expected);

}  // namespace tandem::mvs
