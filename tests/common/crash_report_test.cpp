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
              "crash_report_test: fatal signal 11 \\(Segmentation fault\\) at address 0x0; pc 0x[0-9a-f]+, "
              "return address on top of the stack 0x[0-9a-f]+; stack of the thread that got it:\n"
              "(.*\n)+executable mappings:\n(.*r-xp.*\n)+");
}

TEST(CrashReportTest, TheProcessStillEndsByTheSignal) {
  GTEST_FLAG_SET(death_test_style, "threadsafe");
  EXPECT_EXIT(CrashWith(SIGABRT), testing::KilledBySignal(SIGABRT), "fatal signal 6 \\(Aborted\\)");
  EXPECT_EXIT(CrashWith(SIGFPE), testing::KilledBySignal(SIGFPE), "fatal signal 8 \\(Floating point exception\\)");
}

}  // namespace
}  // namespace tandem
