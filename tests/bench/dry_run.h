// The evaluation programs' dry run. With SCANCLEAN_DRY_RUN=1 in the environment (as the
// documentation test runs every documented command, and as the scripts/ honour it), a program
// stops once its arguments are read and checked: it prints what it would run and exits 0. A
// documented command line with a flag, mode or value the program no longer takes still fails.
#ifndef SCANCLEAN_TESTS_BENCH_DRY_RUN_H_
#define SCANCLEAN_TESTS_BENCH_DRY_RUN_H_

#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>

namespace scanclean::bench {

inline bool DryRun() {
  const char* v = std::getenv("SCANCLEAN_DRY_RUN");
  return v != nullptr && std::strcmp(v, "1") == 0;
}

// Under a dry run: prints "PROGRAM: dry run: would run WHAT" and exits 0. Otherwise returns.
inline void StopIfDryRun(const char* program, const std::string& what) {
  if (!DryRun()) return;
  std::printf("%s: dry run: would run %s\n", program, what.c_str());
  std::exit(0);
}

}  // namespace scanclean::bench

#endif  // SCANCLEAN_TESTS_BENCH_DRY_RUN_H_
