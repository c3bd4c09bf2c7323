// tandem_mvs_train: trains CVA-MVSNet on windows rendered on the fly, in
// runs that each stop after a time budget and resume from the checkpoint
// folder (see server/mvs/README.md for the project's training command).
//
//   tandem_mvs_train --checkpoint-dir DIR [--device cpu|cuda[:N]] [--steps N]
//       [--max-minutes M] [--max-run-steps N] [--width W] [--height H] [--views V]
//       [--planes 48,4,4] [--no-view-aggregation] [--lr 0.004] [--data-seed S]
//       [--validation-seed S] [--validation-windows N] [--init-seed S]
//       [--repeat-windows N] [--photometric-probability P] [--log-every N]
//       [--validate-every N] [--checkpoint-every N] [--export FILE] [--export-fp16]
//
// --steps is the planned length of the whole training (the learning-rate
// schedule); each run stops at --max-minutes or --max-run-steps, saves the
// checkpoint and writes DIR/weights.safetensors (or --export) for inference.
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <sstream>
#include <string>

#include "tandem/mvs/mvs_device.h"
#include "tandem/mvs/trainer.h"

namespace {

using namespace tandem;
using Clock = std::chrono::steady_clock;

void Usage() {
  std::cerr
      << "usage: tandem_mvs_train --checkpoint-dir DIR [--device cpu|cuda[:N]] [--steps N]\n"
         "         [--max-minutes M] [--max-run-steps N] [--width W] [--height H] [--views V]\n"
         "         [--planes 48,4,4] [--no-view-aggregation] [--lr 0.004] [--data-seed S]\n"
         "         [--validation-seed S] [--validation-windows N] [--init-seed S] [--repeat-windows N]\n"
         "         [--photometric-probability P] [--log-every N] [--validate-every N]\n"
         "         [--checkpoint-every N] [--export FILE] [--export-fp16]\n"
         "Trains CVA-MVSNet on rendered windows; resumes from DIR/checkpoint.safetensors when present.\n";
}

int Fail(const Status& s) {
  std::cerr << "tandem_mvs_train: " << s.ToString() << "\n";
  return 1;
}

int Run(int argc, char** argv) {
  mvs::TrainingOptions options;
  options.model.device = "cpu";
  std::string dir, export_path;
  bool export_fp16 = false;
  double max_minutes = 9.0;
  long max_run_steps = -1;
  int log_every = 10, validate_every = 500, checkpoint_every = 500;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) {
        std::cerr << "tandem_mvs_train: " << a << " needs a value\n";
        std::exit(2);
      }
      return argv[++i];
    };
    auto number = [&]() {
      const std::string v = value();
      char* end = nullptr;
      const double x = std::strtod(v.c_str(), &end);
      if (v.empty() || *end || !std::isfinite(x)) {
        std::cerr << "tandem_mvs_train: " << a << " needs a number, got '" << v << "'\n";
        std::exit(2);
      }
      return x;
    };
    auto integer = [&](double min) {
      const double x = number();
      if (x != std::floor(x) || x < min || x > 9.0e15) {
        std::cerr << "tandem_mvs_train: " << a << " needs an integer >= " << min << "\n";
        std::exit(2);
      }
      return x;
    };
    if (a == "--checkpoint-dir") dir = value();
    else if (a == "--device") options.model.device = value();
    else if (a == "--steps") options.planned_steps = int(integer(1));
    else if (a == "--max-minutes") max_minutes = number();
    else if (a == "--max-run-steps") max_run_steps = long(integer(0));
    else if (a == "--width") options.data.width = int(integer(32));
    else if (a == "--height") options.data.height = int(integer(32));
    else if (a == "--views") options.data.num_views = options.model.num_views = int(integer(2));
    else if (a == "--planes") {
      std::stringstream in(value());
      std::string item;
      for (int s = 0; s < mvs::kNumStages; ++s) {
        if (!std::getline(in, item, ',')) {
          std::cerr << "tandem_mvs_train: --planes needs three comma-separated counts\n";
          return 2;
        }
        options.model.planes_per_stage[size_t(s)] = std::atoi(item.c_str());
      }
    } else if (a == "--no-view-aggregation") options.model.view_aggregation = false;
    else if (a == "--lr") options.learning_rate = number();
    else if (a == "--data-seed") options.data_seed = uint64_t(integer(0));
    else if (a == "--validation-seed") options.validation_seed = uint64_t(integer(0));
    else if (a == "--validation-windows") options.validation_windows = int(integer(0));
    else if (a == "--init-seed") options.init_seed = uint64_t(integer(0));
    else if (a == "--repeat-windows") options.repeat_windows = int(integer(0));
    else if (a == "--photometric-probability") options.data.photometric_probability = number();
    else if (a == "--log-every") log_every = int(integer(1));
    else if (a == "--validate-every") validate_every = int(integer(0));
    else if (a == "--checkpoint-every") checkpoint_every = int(integer(0));
    else if (a == "--export") export_path = value();
    else if (a == "--export-fp16") export_fp16 = true;
    else if (a == "-h" || a == "--help") {
      Usage();
      return 0;
    } else {
      std::cerr << "tandem_mvs_train: unknown argument '" << a << "'\n";
      Usage();
      return 2;
    }
  }
  if (dir.empty()) {
    Usage();
    return 2;
  }
  if (export_path.empty()) export_path = dir + "/weights.safetensors";
  const auto start = Clock::now();
  auto elapsed_min = [&] { return std::chrono::duration<double>(Clock::now() - start).count() / 60.0; };

  auto description = mvs::DeviceDescription(options.model.device);
  if (!description.ok()) return Fail(description.status());
  auto created = mvs::Trainer::Create(options, dir);
  if (!created.ok()) return Fail(created.status());
  mvs::Trainer& trainer = **created;
  std::printf("tandem_mvs_train: LibTorch %s on %s (%s); %dx%d, %d views, planes %d/%d/%d; %s at step %d of %d; "
              "data seed %llu, validation seed %llu, init seed %llu\n",
              mvs::TorchVersion().c_str(), options.model.device.c_str(), description->c_str(), options.data.width,
              options.data.height, options.data.num_views, options.model.planes_per_stage[0],
              options.model.planes_per_stage[1], options.model.planes_per_stage[2],
              trainer.resumed() ? "resumed" : "new run", trainer.step(), options.planned_steps,
              (unsigned long long)options.data_seed, (unsigned long long)options.validation_seed,
              (unsigned long long)options.init_seed);
  std::fflush(stdout);

  auto validate = [&]() -> Status {
    if (options.validation_windows == 0) return Status::Ok();
    auto v = trainer.Validate();
    if (!v.ok()) return v.status();
    std::printf("validation at step %d: loss %.4f  abs %.2f cm  a1 %.1f %%  (%d held-out windows)\n", trainer.step(),
                v->loss, 100.0 * v->abs_m, 100.0 * v->a1, v->windows);
    std::fflush(stdout);
    return Status::Ok();
  };
  if (!trainer.resumed()) {
    if (Status s = validate(); !s.ok()) return Fail(s);
  }

  double loss_sum = 0.0, step_s = 0.0, wait_s = 0.0;
  std::array<double, mvs::kNumStages> stage_sum{};
  int logged = 0, run_steps = 0;
  bool stopped_by_time = false;
  while (trainer.step() < options.planned_steps) {
    if (max_run_steps >= 0 && run_steps >= max_run_steps) break;
    if (elapsed_min() >= max_minutes) {
      stopped_by_time = true;
      break;
    }
    auto r = trainer.Step();
    if (!r.ok()) {
      // Keep the last good state.
      (void)trainer.SaveCheckpoint();
      return Fail(r.status());
    }
    ++run_steps;
    loss_sum += r->loss;
    for (int s = 0; s < mvs::kNumStages; ++s) stage_sum[size_t(s)] += r->stage_loss[size_t(s)];
    step_s += r->step_s;
    wait_s += r->data_wait_s;
    ++logged;
    if (r->step % log_every == 0 || r->step == options.planned_steps) {
      const double per_step = (step_s + wait_s) / logged;
      const double eta_min = per_step * double(options.planned_steps - r->step) / 60.0;
      std::printf("step %d/%d  loss %.4f (stages %.4f %.4f %.4f)  lr %.3g  %.3f s/step (data wait %.3f s)  "
                  "run %.1f min, eta %.0f min\n",
                  r->step, options.planned_steps, loss_sum / logged, stage_sum[0] / logged, stage_sum[1] / logged,
                  stage_sum[2] / logged, r->learning_rate, per_step, wait_s / logged, elapsed_min(), eta_min);
      std::fflush(stdout);
      loss_sum = step_s = wait_s = 0.0;
      stage_sum = {};
      logged = 0;
    }
    if (checkpoint_every > 0 && r->step % checkpoint_every == 0) {
      if (Status s = trainer.SaveCheckpoint(); !s.ok()) return Fail(s);
    }
    if (validate_every > 0 && r->step % validate_every == 0) {
      if (Status s = validate(); !s.ok()) return Fail(s);
    }
  }
  if (Status s = trainer.SaveCheckpoint(); !s.ok()) return Fail(s);
  if (validate_every == 0 || trainer.step() % validate_every != 0) {
    if (Status s = validate(); !s.ok()) return Fail(s);
  }
  const mvs::WeightStorage storage = export_fp16 ? mvs::WeightStorage::kFloat16 : mvs::WeightStorage::kFloat32;
  if (Status s = trainer.ExportWeights(export_path, storage); !s.ok()) return Fail(s);
  std::printf("%s after %d steps this run (%.1f min): checkpoint %s/%s at step %d, inference weights %s\n",
              trainer.step() >= options.planned_steps ? "training complete"
              : stopped_by_time                      ? "time budget reached"
                                                     : "step budget reached",
              run_steps, elapsed_min(), dir.c_str(), mvs::kCheckpointFileName, trainer.step(), export_path.c_str());
  return 0;
}

}  // namespace

int main(int argc, char** argv) { return Run(argc, argv); }
