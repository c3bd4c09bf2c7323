#include "test_utils.h"

#include <cstdlib>
#include <filesystem>
#include <random>

namespace tandem::testing {

std::string SharedDataDir() {
  if (const char* env = std::getenv("TANDEM_SHARED_DATA")) return env;
  return TANDEM_SHARED_DATA_DIR;
}

std::string SharedDataPath(const std::string& relative) {
  const std::filesystem::path p = std::filesystem::path(SharedDataDir()) / relative;
  return std::filesystem::exists(p) ? p.string() : std::string();
}

std::string SourceDir() { return TANDEM_SOURCE_DIR; }

std::string MakeTempDir(const std::string& prefix) {
  std::random_device rd;
  for (int attempt = 0; attempt < 100; ++attempt) {
    const auto p = std::filesystem::temp_directory_path() / (prefix + "-" + std::to_string(rd()));
    if (std::filesystem::create_directories(p)) return p.string();
  }
  ADD_FAILURE() << "cannot create a temp dir for " << prefix;
  return {};
}

}  // namespace tandem::testing
