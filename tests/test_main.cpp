// main() of every test binary: GoogleTest's, plus the crash report, so a
// test that dies of a signal (on a GPU host, in CI) leaves its stack in the log.
#include <gtest/gtest.h>

#include "tandem/common/crash_report.h"

int main(int argc, char** argv) {
  tandem::InstallCrashReport(argv[0]);
  testing::InitGoogleTest(&argc, argv);
  return RUN_ALL_TESTS();
}
