// tandem_mvs_convert: writes the weights of the authors' TorchScript export
// of CVA-MVSNet (imported into the project's network, batch norm folded) as
// a project weight file, and checks a weight file.
//
//   tandem_mvs_convert --torchscript FILE.pt --out FILE.safetensors [--fp16]
//   tandem_mvs_convert --check FILE.safetensors
#include <cstdio>
#include <iostream>
#include <string>

#include "tandem/mvs/cva_mvsnet.h"
#include "tandem/mvs/weight_file.h"

namespace {

using namespace tandem;

int Fail(const Status& s) {
  std::cerr << "tandem_mvs_convert: " << s.ToString() << "\n";
  return 1;
}

int Check(const std::string& path) {
  auto file = mvs::LoadWeightFile(path);
  if (!file.ok()) return Fail(file.status());
  std::printf("%s: ok, %zu tensors, %zu values\n", path.c_str(), file->weights.num_tensors(),
              file->weights.num_values());
  for (const auto& [key, value] : file->metadata) std::printf("  %s = %s\n", key.c_str(), value.c_str());
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  std::string torchscript, out, check;
  bool fp16 = false;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if ((a == "--torchscript" || a == "--out" || a == "--check") && i + 1 < argc) {
      (a == "--torchscript" ? torchscript : a == "--out" ? out : check) = argv[++i];
    } else if (a == "--fp16") {
      fp16 = true;
    } else {
      std::cerr << "usage: tandem_mvs_convert --torchscript FILE.pt --out FILE.safetensors [--fp16]\n"
                   "       tandem_mvs_convert --check FILE.safetensors\n";
      return 2;
    }
  }
  if (!check.empty()) return Check(check);
  if (torchscript.empty() || out.empty()) {
    std::cerr << "tandem_mvs_convert: needs --torchscript and --out (or --check)\n";
    return 2;
  }
  const mvs::MvsOptions options;  // the authors' released architecture
  auto weights = mvs::ImportTorchScriptWeights(torchscript, options);
  if (!weights.ok()) return Fail(weights.status());
  const Status s = mvs::SaveWeightFile(out, *weights, options,
                                       fp16 ? mvs::WeightStorage::kFloat16 : mvs::WeightStorage::kFloat32,
                                       {{"source", "authors' TorchScript export " + torchscript}});
  if (!s.ok()) return Fail(s);
  return Check(out);
}
