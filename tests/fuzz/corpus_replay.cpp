// tandem_fuzz_replay: runs every file of the given corpus folders (or files)
// through the message fuzz target once, without libFuzzer (a plain gcc
// build; the ctest fuzz_corpus_replay). A crash or sanitizer report fails it.
//   tandem_fuzz_replay DIR_OR_FILE...
//   tandem_fuzz_replay --write-seeds DIR   writes the seed corpus (tests/fuzz/corpus/message)
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <vector>

#include "message_fuzzer.h"

namespace fs = std::filesystem;

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(stderr, "usage: tandem_fuzz_replay DIR_OR_FILE... | --write-seeds DIR\n");
    return 2;
  }
  if (std::string(argv[1]) == "--write-seeds") {
    if (argc != 3) {
      std::fprintf(stderr, "tandem_fuzz_replay: --write-seeds needs a folder\n");
      return 2;
    }
    fs::create_directories(argv[2]);
    for (const auto& [name, bytes] : tandem::fuzz::MakeSeeds()) {
      std::ofstream out(fs::path(argv[2]) / name, std::ios::binary);
      out.write(bytes.data(), std::streamsize(bytes.size()));
      if (!out) {
        std::fprintf(stderr, "tandem_fuzz_replay: cannot write %s/%s\n", argv[2], name.c_str());
        return 1;
      }
    }
    std::printf("wrote %zu seeds to %s\n", tandem::fuzz::MakeSeeds().size(), argv[2]);
    return 0;
  }
  std::vector<fs::path> files;
  for (int i = 1; i < argc; ++i) {
    std::error_code ec;
    if (fs::is_directory(argv[i], ec)) {
      for (const auto& e : fs::recursive_directory_iterator(argv[i], ec)) {
        if (e.is_regular_file()) files.push_back(e.path());
      }
    } else if (fs::is_regular_file(argv[i], ec)) {
      files.push_back(argv[i]);
    } else {
      std::fprintf(stderr, "tandem_fuzz_replay: %s is neither a file nor a folder\n", argv[i]);
      return 2;
    }
  }
  if (files.empty()) {
    std::fprintf(stderr, "tandem_fuzz_replay: no corpus files found\n");
    return 2;
  }
  const auto t0 = std::chrono::steady_clock::now();
  for (const fs::path& f : files) {
    std::ifstream in(f, std::ios::binary);
    std::stringstream ss;
    ss << in.rdbuf();
    const std::string bytes = ss.str();
    const auto t = std::chrono::steady_clock::now();
    tandem::fuzz::RunOneInput(reinterpret_cast<const uint8_t*>(bytes.data()), bytes.size());
    const double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t).count();
    if (ms > 1000) std::printf("slow input: %s took %.0f ms\n", f.string().c_str(), ms);
  }
  std::printf("replayed %zu inputs in %.2f s\n", files.size(),
              std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  return 0;
}
