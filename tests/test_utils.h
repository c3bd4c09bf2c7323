// Helpers shared by all test binaries.
#pragma once

#include <string>

#include <gtest/gtest.h>

namespace tandem::testing {

/// ../shared/data beside the checkout (overridable with TANDEM_SHARED_DATA).
std::string SharedDataDir();
/// The path of `relative` under SharedDataDir(), or "" if it does not exist.
std::string SharedDataPath(const std::string& relative);
/// The repository root.
std::string SourceDir();
/// A fresh empty directory for this test (removed at process exit is not
/// guaranteed; it lives under the system temp dir).
std::string MakeTempDir(const std::string& prefix);

}  // namespace tandem::testing

/// Skips the current test, saying which shared file is missing.
#define TANDEM_REQUIRE_SHARED(var, relative)                                             \
  const std::string var = ::tandem::testing::SharedDataPath(relative);                  \
  if (var.empty()) {                                                                     \
    GTEST_SKIP() << "needs " << ::tandem::testing::SharedDataDir() << "/" << (relative) \
                 << " (the project's shared reference data), which is absent";          \
  }
