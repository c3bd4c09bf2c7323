// Importer of the authors' frozen TorchScript CVA-MVSNet: walks the forward
// graph, collects every convolution whose weight is a constant (in execution
// order, each constant once) and the batch norm applied to its output, and
// matches them to the project's layers by kind.
#include <fstream>
#include <map>
#include <optional>
#include <sstream>

#include <torch/csrc/jit/ir/constants.h>
#include <torch/csrc/jit/ir/ir.h>
#include <torch/script.h>

#include "tandem/mvs/cva_mvsnet.h"
#include "tandem/mvs/internal/network.h"

namespace tandem::mvs {
namespace {

using torch::jit::Node;
using torch::jit::Value;

// One convolution of the module.
struct ModuleConv {
  int ordinal = 0;  // 1-based position among the module's distinct convolutions
  int dims = 0;
  torch::Tensor weight, bias;
  std::vector<int64_t> stride, padding, output_padding;
  bool transposed = false;
  std::optional<std::array<torch::Tensor, 4>> bn;  // weight, bias, mean, var
  double bn_eps = 1e-5;

  std::string Describe() const {
    std::ostringstream s;
    auto join = [](const std::vector<int64_t>& v) {
      std::string r;
      for (size_t i = 0; i < v.size(); ++i) r += (i ? "x" : "") + std::to_string(v[i]);
      return r;
    };
    std::vector<int64_t> shape(weight.sizes().begin(), weight.sizes().end());
    s << "the module's convolution #" << ordinal << " (" << (transposed ? "transposed " : "") << dims
      << "D, weight " << join(shape) << ", stride " << join(stride) << ", padding " << join(padding);
    if (transposed) s << ", output padding " << join(output_padding);
    s << (bias.defined() ? ", bias" : ", no bias") << (bn ? ", batch norm" : "") << ")";
    return s.str();
  }
};

std::optional<c10::IValue> Constant(Node* node, size_t input) {
  if (input >= node->inputs().size()) return std::nullopt;
  return torch::jit::toIValue(node->input(input));
}

std::optional<torch::Tensor> ConstantTensor(Node* node, size_t input) {
  auto v = Constant(node, input);
  if (!v || !v->isTensor()) return std::nullopt;
  return v->toTensor();
}

// An int list given as a constant or built from constant ints
// (prim::ListConstruct, as frozen graphs keep them).
std::vector<int64_t> IntList(Node* node, size_t input, int dims, int64_t fallback) {
  std::vector<int64_t> out;
  if (input < node->inputs().size()) {
    Value* value = node->input(input);
    if (auto v = torch::jit::toIValue(value); v && v->isIntList()) {
      out = v->toIntVector();
    } else if (value->node()->kind() == c10::Symbol::fromQualString("prim::ListConstruct")) {
      for (Value* element : value->node()->inputs()) {
        auto e = torch::jit::toIValue(element);
        if (!e || !e->isInt()) return std::vector<int64_t>(size_t(dims), -1);  // not constant: matches nothing
        out.push_back(e->toInt());
      }
    }
  }
  if (out.empty()) return std::vector<int64_t>(size_t(dims), fallback);
  if (out.size() == 1 && dims > 1) out.assign(size_t(dims), out[0]);
  return out;
}

bool ConstantBool(Node* node, size_t input, bool fallback) {
  auto v = Constant(node, input);
  return v && v->isBool() ? v->toBool() : fallback;
}

// Reads a convolution node. Argument positions per operator:
//   aten::_convolution(x, w, b, stride, padding, dilation, transposed, output_padding, groups, ...)
//   aten::conv2d/conv3d(x, w, b, stride, padding, dilation, groups)
//   aten::conv_transpose3d(x, w, b, stride, padding, output_padding, groups, dilation)
//   aten::cudnn_convolution_relu(x, w, b, stride, padding, dilation, groups)   (CUDA export)
std::optional<ModuleConv> ReadConvolution(Node* node) {
  const std::string kind = node->kind().toQualString();
  const bool generic = kind == "aten::_convolution";
  const bool plain = kind == "aten::conv2d" || kind == "aten::conv3d" || kind == "aten::cudnn_convolution_relu" ||
                     kind == "aten::cudnn_convolution_add_relu";
  const bool transposed_op = kind == "aten::conv_transpose3d" || kind == "aten::conv_transpose2d";
  if (!generic && !plain && !transposed_op) return std::nullopt;
  auto weight = ConstantTensor(node, 1);
  if (!weight) return std::nullopt;
  ModuleConv c;
  c.weight = *weight;
  c.dims = int(c.weight.dim()) - 2;
  if (auto b = ConstantTensor(node, 2)) c.bias = *b;
  c.stride = IntList(node, 3, c.dims, 1);
  c.padding = IntList(node, 4, c.dims, 0);
  c.output_padding = std::vector<int64_t>(size_t(c.dims), 0);
  if (generic) {
    c.transposed = ConstantBool(node, 6, false);
    if (c.transposed) c.output_padding = IntList(node, 7, c.dims, 0);
  } else if (transposed_op) {
    c.transposed = true;
    c.output_padding = IntList(node, 5, c.dims, 0);
  }
  return c;
}

void CollectNodes(torch::jit::Block* block, std::vector<Node*>* nodes) {
  for (Node* node : block->nodes()) {
    nodes->push_back(node);
    for (torch::jit::Block* sub : node->blocks()) CollectNodes(sub, nodes);
  }
}

StatusOr<std::vector<ModuleConv>> ReadModuleConvolutions(torch::jit::Module& module, const std::string& path) {
  auto graph = module.get_method("forward").graph();
  std::vector<Node*> nodes;
  CollectNodes(graph->block(), &nodes);
  std::vector<ModuleConv> convs;
  std::map<const void*, size_t> by_weight;  // a constant used in several views counts once
  std::map<const Value*, size_t> by_output;
  for (Node* node : nodes) {
    if (auto conv = ReadConvolution(node)) {
      const void* key = conv->weight.unsafeGetTensorImpl();
      auto it = by_weight.find(key);
      if (it == by_weight.end()) {
        conv->ordinal = int(convs.size()) + 1;
        it = by_weight.emplace(key, convs.size()).first;
        convs.push_back(std::move(*conv));
      }
      by_output[node->output(0)] = it->second;
      continue;
    }
    if (std::string(node->kind().toQualString()) == "aten::batch_norm") {
      auto source = by_output.find(node->input(0));
      if (source == by_output.end()) continue;
      auto w = ConstantTensor(node, 1), b = ConstantTensor(node, 2), m = ConstantTensor(node, 3),
           v = ConstantTensor(node, 4);
      if (!w || !b || !m || !v) {
        return InvalidArgument(path + ": the batch norm after " + convs[source->second].Describe() +
                               " has non-constant parameters (is the module frozen?)");
      }
      ModuleConv& conv = convs[source->second];
      conv.bn = std::array<torch::Tensor, 4>{*w, *b, *m, *v};
      if (auto eps = Constant(node, 7); eps && eps->isDouble()) conv.bn_eps = eps->toDouble();
    }
  }
  if (convs.empty()) {
    return InvalidArgument(path + ": no convolution with constant weights found (not a frozen CVA-MVSNet export?)");
  }
  return convs;
}

bool SameKind(const ModuleConv& m, const internal::ConvSpec& spec) {
  std::vector<int64_t> shape(m.weight.sizes().begin(), m.weight.sizes().end());
  return m.dims == spec.dims && m.transposed == spec.transposed && shape == spec.WeightShape() &&
         m.stride == spec.stride && m.padding == spec.padding &&
         (!spec.transposed || m.output_padding == spec.output_padding);
}

std::string OptionsSummary(const MvsOptions& o) {
  std::ostringstream s;
  s << "planes per stage " << o.planes_per_stage[0] << "/" << o.planes_per_stage[1] << "/" << o.planes_per_stage[2]
    << ", view aggregation " << (o.view_aggregation ? "on" : "off");
  return s.str();
}

}  // namespace

StatusOr<MvsWeights> ImportTorchScriptWeights(const std::string& path, const MvsOptions& options) {
  TANDEM_RETURN_IF_ERROR(options.Validate());
  if (!std::ifstream(path).good()) return NotFound(path + ": cannot open the TorchScript file");
  torch::jit::Module module;
  try {
    module = torch::jit::load(path, torch::kCPU);
  } catch (const std::exception& e) {
    return DataLoss(path + ": not a loadable TorchScript module: " + e.what());
  }
  std::vector<ModuleConv> convs;
  try {
    TANDEM_ASSIGN_OR_RETURN(convs, ReadModuleConvolutions(module, path));
  } catch (const std::exception& e) {
    return DataLoss(path + ": reading the module's graph failed: " + e.what());
  }

  internal::CvaMvsNetModule net(options);
  const std::vector<internal::NamedLayer> layers = net->Layers();
  std::vector<bool> assigned(layers.size(), false);
  torch::NoGradGuard no_grad;
  for (const ModuleConv& m : convs) {
    // The first unassigned layer of the same kind: layers of one kind appear
    // in the same relative order in the module and in the project's network.
    size_t match = layers.size();
    for (size_t i = 0; i < layers.size() && match == layers.size(); ++i) {
      if (!assigned[i] && SameKind(m, layers[i].second->spec())) match = i;
    }
    if (match == layers.size()) {
      // Name the layer that would have taken it but for stride or padding.
      std::string nearest;
      const std::vector<int64_t> shape(m.weight.sizes().begin(), m.weight.sizes().end());
      for (size_t i = 0; i < layers.size() && nearest.empty(); ++i) {
        const internal::ConvSpec& spec = layers[i].second->spec();
        if (!assigned[i] && spec.transposed == m.transposed && spec.WeightShape() == shape) {
          nearest = "; the layer of that shape, '" + layers[i].first + "', is " + spec.Describe();
        }
      }
      return InvalidArgument(path + ": " + m.Describe() + " fits no remaining layer of the project's network for " +
                             OptionsSummary(options) + nearest + " (weights of another configuration?)");
    }
    assigned[match] = true;
    const std::string& name = layers[match].first;
    internal::ConvUnit layer = layers[match].second;
    const internal::ConvSpec& spec = layer->spec();
    const std::string what = path + ": " + m.Describe() + " -> layer '" + name + "' (" + spec.Describe() + ")";
    if (m.bn) {
      if (!spec.batch_norm) return InvalidArgument(what + ": the layer has no batch norm");
      if (m.bias.defined() != spec.bias) return InvalidArgument(what + ": bias presence differs");
    } else if (spec.batch_norm) {
      // Batch norm folded into the convolution: it must carry the folded bias.
      if (!m.bias.defined()) return InvalidArgument(what + ": neither a batch norm nor a folded bias");
      layer->DropBatchNorm();
    } else if (m.bias.defined() != spec.bias) {
      return InvalidArgument(what + ": bias presence differs");
    }
    auto copy = [&](torch::Tensor& target, const torch::Tensor& source, const char* tensor) -> Status {
      if (source.sizes() != target.sizes()) {
        return InvalidArgument(what + ": " + tensor + " has " + std::to_string(source.numel()) +
                               " values, the layer needs " + std::to_string(target.numel()));
      }
      target.copy_(source.to(torch::kCPU, torch::kFloat32));
      return Status::Ok();
    };
    TANDEM_RETURN_IF_ERROR(copy(layer->weight(), m.weight, "weight"));
    if (m.bias.defined()) TANDEM_RETURN_IF_ERROR(copy(layer->bias(), m.bias, "bias"));
    if (m.bn) {
      internal::BatchNorm& bn = layer->bn();
      TANDEM_RETURN_IF_ERROR(copy(bn->weight, (*m.bn)[0], "batch-norm weight"));
      TANDEM_RETURN_IF_ERROR(copy(bn->bias, (*m.bn)[1], "batch-norm bias"));
      TANDEM_RETURN_IF_ERROR(copy(bn->running_mean, (*m.bn)[2], "batch-norm running mean"));
      TANDEM_RETURN_IF_ERROR(copy(bn->running_var, (*m.bn)[3], "batch-norm running variance"));
      bn->eps = m.bn_eps;
    }
  }
  for (size_t i = 0; i < layers.size(); ++i) {
    if (!assigned[i]) {
      return InvalidArgument(path + ": no weights in the module for layer '" + layers[i].first + "' (" +
                             layers[i].second->spec().Describe() + ") of the project's network for " +
                             OptionsSummary(options));
    }
  }
  // Fold every batch norm with the module's own eps (the weights then need
  // no eps of their own; inference wants them folded anyway).
  net->FoldBatchNorm();
  auto weights = std::make_shared<MvsWeights::Impl>();
  for (const auto& p : net->named_parameters()) weights->tensors[p.key()] = p.value().detach().clone();
  for (const auto& b : net->named_buffers()) weights->tensors[b.key()] = b.value().detach().clone();
  return MvsWeights(std::move(weights));
}

}  // namespace tandem::mvs
