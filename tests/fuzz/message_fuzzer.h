// The message-handler fuzz target (message_fuzzer.cpp), callable from the
// libFuzzer entry point and from the corpus replay / seed writer.
#pragma once

#include <cstddef>
#include <cstdint>
#include <map>
#include <string>

namespace tandem::fuzz {

/// Runs one input through the handlers; always returns 0 (libFuzzer's contract).
int RunOneInput(const uint8_t* data, size_t size);

/// The seed corpus: file name -> bytes (valid sessions, keyframes, windows,
/// mesh requests, and malformed variants of each).
std::map<std::string, std::string> MakeSeeds();

}  // namespace tandem::fuzz
