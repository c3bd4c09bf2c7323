#include "tandem/mvs/torchscript_mvsnet.h"

#include <fstream>

#include <torch/script.h>

#include "tandem/mvs/internal/network.h"

namespace tandem::mvs {

struct TorchScriptMvsNet::Impl {
  MvsOptions options;
  torch::Device device{torch::kCPU};
  torch::jit::Module module;
};

TorchScriptMvsNet::TorchScriptMvsNet(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
TorchScriptMvsNet::~TorchScriptMvsNet() = default;

StatusOr<std::unique_ptr<TorchScriptMvsNet>> TorchScriptMvsNet::Load(const std::string& path,
                                                                     const MvsOptions& options) {
  TANDEM_RETURN_IF_ERROR(options.Validate());
  TANDEM_ASSIGN_OR_RETURN(torch::Device device, internal::ParseDevice(options.device));
  if (!std::ifstream(path).good()) return NotFound(path + ": cannot open the TorchScript file");
  auto impl = std::make_unique<Impl>();
  impl->options = options;
  impl->device = device;
  try {
    impl->module = torch::jit::load(path, device);
    impl->module.eval();
  } catch (const c10::Error& e) {
    return DataLoss(path + ": not a loadable TorchScript module on " + options.device + ": " +
                    e.what_without_backtrace());
  } catch (const std::exception& e) {
    return DataLoss(path + ": not a loadable TorchScript module on " + options.device + ": " + e.what());
  }
  return std::unique_ptr<TorchScriptMvsNet>(new TorchScriptMvsNet(std::move(impl)));
}

StatusOr<MvsOutput> TorchScriptMvsNet::Predict(const MvsWindow& window) {
  TANDEM_RETURN_IF_ERROR(ValidateWindow(window, impl_->options));
  if (window.images.size() != window.T_world_cam.size()) {
    return InvalidArgument("the window has " + std::to_string(window.images.size()) + " images and " +
                           std::to_string(window.T_world_cam.size()) + " poses");
  }
  try {
    torch::NoGradGuard no_grad;
    const std::vector<int> order = internal::ViewOrder(window);
    std::vector<const ImageRgb*> images;
    torch::Tensor cam_to_world = torch::empty({1, int64_t(order.size()), 4, 4}, torch::kFloat32);
    auto c2w = cam_to_world.accessor<float, 4>();
    for (size_t i = 0; i < order.size(); ++i) {
      images.push_back(&window.images[size_t(order[i])]);
      const Eigen::Matrix4d T = window.T_world_cam[size_t(order[i])].matrix();
      for (int r = 0; r < 4; ++r)
        for (int c = 0; c < 4; ++c) c2w[0][int64_t(i)][r][c] = float(T(r, c));
    }
    const torch::Device dev = impl_->device;
    std::vector<c10::IValue> stage_K;
    for (int s = 0; s < kNumStages; ++s) {
      const Eigen::Matrix3d K = internal::StageIntrinsics(window.camera, s);
      torch::Tensor k = torch::empty({1, 3, 3}, torch::kFloat32);
      for (int r = 0; r < 3; ++r)
        for (int c = 0; c < 3; ++c) k[0][r][c] = float(K(r, c));
      stage_K.emplace_back(k.to(dev));
    }
    std::vector<c10::IValue> inputs;
    inputs.emplace_back(internal::ImagesToTensor(images).unsqueeze(0).to(dev));
    inputs.emplace_back(c10::ivalue::Tuple::create(std::move(stage_K)));
    inputs.emplace_back(cam_to_world.to(dev));
    inputs.emplace_back(torch::full({1}, float(window.depth_min_m)).to(dev));
    inputs.emplace_back(torch::full({1}, float(window.depth_max_m)).to(dev));
    inputs.emplace_back(torch::full({1}, float(impl_->options.discard_percentage)).to(dev));
    const auto outputs = impl_->module.forward(inputs).toTuple();
    const auto stage3 = outputs->elements().at(kNumStages - 1).toTuple();
    return MvsOutput{internal::TensorToImage(stage3->elements().at(0).toTensor()),
                     internal::TensorToImage(stage3->elements().at(1).toTensor())};
  } catch (const std::exception& e) {
    return Internal(std::string("the TorchScript CVA-MVSNet failed: ") + e.what());
  }
}

}  // namespace tandem::mvs
