#include "tandem/common/crash_report.h"

#include <csignal>
#include <cstdlib>

#include <gtest/gtest.h>

namespace tandem {
namespace {

// Kept out of line so the stack has a frame of ours to show.
[[gnu::noinline]] void CrashWith(int sig) {
  InstallCrashReport("crash_report_test");
  std::raise(sig);
  std::abort();  // not reached: the handler re-raises with the default action
}

// A read through a pointer the compiler cannot see is null.
[[gnu::noinline]] int ReadThrough(volatile int* p) {
  InstallCrashReport("crash_report_test");
  return *p;
}

TEST(CrashReportTest, ASegfaultNamesTheProgramSignalAddressAndPrintsTheStackAndMappings) {
  GTEST_FLAG_SET(death_test_style, "threadsafe");
  volatile int* volatile null = nullptr;
  EXPECT_EXIT(ReadThrough(null), testing::KilledBySignal(SIGSEGV),
              "crash_report_test: fatal signal 11 \\(Segmentation fault\\) at address 0x0; pc 0x[0-9a-f]+; "
              "stack of the thread that got it:\n(.*\n)+executable mappings:\n(.*r-xp.*\n)+"
              "return address on top of the stack 0x[0-9a-f]+\n");
}

// Recurses until the stack runs out (not a tail call: the buffer is used after).
// (`limit` comes from the caller so the compiler cannot see that it never stops.)
[[gnu::noinline]] int Deeper(int n, long limit) {
  volatile char buffer[4096];
  buffer[0] = char(n);
  if (n >= limit) return buffer[0];
  return Deeper(n + 1, limit) + buffer[0];
}

[[gnu::noinline]] void OverflowTheStack() {
  InstallCrashReport("crash_report_test");
  volatile long limit = 1L << 40;  // far beyond any stack
  std::exit(Deeper(0, limit));
}

TEST(CrashReportTest, AStackOverflowIsReportedToo) {
  GTEST_FLAG_SET(death_test_style, "threadsafe");
  EXPECT_EXIT(OverflowTheStack(), testing::KilledBySignal(SIGSEGV),
              "crash_report_test: fatal signal 11 \\(Segmentation fault\\) at address 0x[0-9a-f]+; pc");
}

TEST(CrashReportTest, TheProcessStillEndsByTheSignal) {
  GTEST_FLAG_SET(death_test_style, "threadsafe");
  EXPECT_EXIT(CrashWith(SIGABRT), testing::KilledBySignal(SIGABRT), "fatal signal 6 \\(Aborted\\)");
  EXPECT_EXIT(CrashWith(SIGFPE), testing::KilledBySignal(SIGFPE), "fatal signal 8 \\(Floating point exception\\)");
}

}  // namespace
}  // namespace tandem
