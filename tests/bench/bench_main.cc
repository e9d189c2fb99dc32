// main() of the Google Benchmark programs that run the tools in process: the allocator policy
// of the server and the command line (server/core/memory.h) first, so that the benchmarks
// measure what a scanclean process does.
#include <benchmark/benchmark.h>

#include "server/core/memory.h"

int main(int argc, char** argv) {
  scanclean::KeepFreedMemory();
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
