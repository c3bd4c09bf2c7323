// Training of CVA-MVSNet on rendered windows (training_data.h), in C++.
//
// One step: a window of keyframes with ground-truth depth; the network in
// training mode (batch norm with batch statistics, running statistics
// updated with momentum 0.1, not folded); loss = the sum over the three
// stages of the mean |depth_s - gt_s| over the pixels with ground truth,
// gt_s being the ground truth subsampled to stage s (pixel j of a stage with
// stride f is image pixel f*j, as the stage intrinsics assume); Adam
// (beta 0.9, 0.999, eps 1e-8) with the learning rate falling linearly from
// learning_rate at step 0 to learning_rate * final_learning_rate_fraction at
// planned_steps. One window per step.
//
// Checkpoints (checkpoint_dir/checkpoint.safetensors, the weight-file layout
// with format "tandem-cva-mvsnet-checkpoint") hold the network with separate
// batch norm, Adam's moments, the step and every option that decides the
// run (seeds included); windows are a function of (data seed, step), so a
// resumed run continues exactly where the last stopped, and training can be
// spread over several short runs. ExportWeights folds batch norm and writes
// an inference weight file (weight_file.h).
//
// Weight initialisation seeds LibTorch's global generator (init_seed).
#pragma once

#include <array>
#include <cstdint>
#include <memory>
#include <string>

#include "tandem/common/status.h"
#include "tandem/mvs/cva_mvsnet.h"
#include "tandem/mvs/mvs_options.h"
#include "tandem/mvs/training_data.h"
#include "tandem/mvs/weight_file.h"

namespace tandem::mvs {

inline constexpr char kCheckpointFormat[] = "tandem-cva-mvsnet-checkpoint";
inline constexpr char kCheckpointFileName[] = "checkpoint.safetensors";

struct TrainingOptions {
  /// Architecture and device ("cpu", "cuda[:N]"); num_views must equal
  /// data.num_views; precision must be fp32.
  MvsOptions model;
  TrainingDataOptions data;
  uint64_t data_seed = 1;              ///< training windows
  uint64_t validation_seed = 1000001;  ///< held-out windows (another room stream)
  int validation_windows = 4;          ///< 0 = no validation
  uint64_t init_seed = 7;              ///< weight initialisation
  int planned_steps = 20000;           ///< the learning-rate schedule's length
  double learning_rate = 0.004;
  double final_learning_rate_fraction = 0.01;
  double adam_beta1 = 0.9, adam_beta2 = 0.999, adam_epsilon = 1e-8;
  double batch_norm_momentum = 0.1;
  /// > 0: cycle over the first N training windows (tests, overfitting).
  int repeat_windows = 0;
  /// Windows rendered ahead of training by a background thread.
  int prefetch_windows = 3;
  Status Validate() const;  ///< names the field
};

struct StepReport {
  int step = 0;  ///< steps done after this one
  double loss = 0.0;
  std::array<double, kNumStages> stage_loss{};  ///< metres
  double learning_rate = 0.0;
  double data_wait_s = 0.0;  ///< time spent waiting for the window
  double step_s = 0.0;       ///< forward, backward and update
};

struct ValidationReport {
  int windows = 0;
  double loss = 0.0;   ///< the training loss, eval mode
  double abs_m = 0.0;  ///< mean |depth - gt| (stage 3), mean over windows
  double a1 = 0.0;     ///< share with |depth - gt| / gt < 0.1, mean over windows
};

class Trainer {
 public:
  /// A new run, or the run saved in `checkpoint_dir` (created if missing)
  /// if that holds a checkpoint; then `options` must equal the saved ones in
  /// every field that decides the run, else InvalidArgument names the field
  /// (device, prefetch and validation size may differ).
  static StatusOr<std::unique_ptr<Trainer>> Create(const TrainingOptions& options, const std::string& checkpoint_dir);
  ~Trainer();

  int step() const;
  bool resumed() const;
  double LearningRate(int step) const;

  /// One training step on the next window.
  StatusOr<StepReport> Step();
  /// Depth metrics on the held-out windows (eval mode, no update).
  StatusOr<ValidationReport> Validate();
  /// Writes checkpoint_dir/checkpoint.safetensors (atomically).
  Status SaveCheckpoint();
  /// Inference weights (batch norm folded) to `path`.
  Status ExportWeights(const std::string& path, WeightStorage storage = WeightStorage::kFloat32) const;
  /// The current weights, batch norm separate.
  MvsWeights weights() const;

  struct Impl;

 private:
  explicit Trainer(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace tandem::mvs
