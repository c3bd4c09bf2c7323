// Runs the authors' frozen TorchScript export of CVA-MVSNet
// (tandem_cva_mvsnet_*.pt) on an MvsWindow: the side-by-side reference for
// the project's own network (accuracy, speed, equality tests).
#pragma once

#include <memory>
#include <string>

#include "tandem/common/status.h"
#include "tandem/mvs/cva_mvsnet.h"
#include "tandem/mvs/mvs_options.h"

namespace tandem::mvs {

class TorchScriptMvsNet {
 public:
  /// Loads the module onto options.device. The export fixes the view count
  /// (7 for the released model); options.num_views must match it.
  static StatusOr<std::unique_ptr<TorchScriptMvsNet>> Load(const std::string& path, const MvsOptions& options = {});
  ~TorchScriptMvsNet();

  /// Builds the module's inputs exactly as the authors' C++ caller does
  /// (reference first, intrinsics per stage, discard percentage) and returns
  /// its stage-3 depth and confidence.
  StatusOr<MvsOutput> Predict(const MvsWindow& window);

  struct Impl;

 private:
  explicit TorchScriptMvsNet(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace tandem::mvs
