// Temporary directories of the test programs.
#ifndef SCANCLEAN_TESTS_TEMP_DIR_H_
#define SCANCLEAN_TESTS_TEMP_DIR_H_

#include <gtest/gtest.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <string>
#include <system_error>

namespace scanclean::testing {

// This process's directory under the test temp dir, created on first use and removed when the
// process exits, so that two runs of the same test program at once (two checkouts, or a
// test repeated beside a suite) never share a file.
inline std::filesystem::path ProcessTempDir() {
  // Never destroyed: the exit handler below still reads it.
  static const std::string* const root = [] {
    auto* dir = new std::string(
        (std::filesystem::path(::testing::TempDir()) / ("scanclean_" + std::to_string(::getpid())))
            .string());
    std::error_code ignored;
    std::filesystem::remove_all(*dir, ignored);
    std::filesystem::create_directories(*dir);
    return dir;
  }();
  static const bool cleanup = [] {
    return std::atexit([] {
             std::error_code ignored;
             std::filesystem::remove_all(*root, ignored);
           }) == 0;
  }();
  (void)cleanup;
  return *root;
}

// A fresh, empty directory `name` in ProcessTempDir().
inline std::filesystem::path FreshTempDir(const std::string& name) {
  const std::filesystem::path dir = ProcessTempDir() / name;
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  return dir;
}

}  // namespace scanclean::testing

#endif  // SCANCLEAN_TESTS_TEMP_DIR_H_
