// libFuzzer's entry point for the message fuzz target (clang, TANDEM_FUZZ).
#include "message_fuzzer.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) { return tandem::fuzz::RunOneInput(data, size); }
