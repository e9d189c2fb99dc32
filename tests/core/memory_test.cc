#include "server/core/memory.h"

#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#if defined(__GLIBC__)
#include <malloc.h>
#endif

#include "gtest/gtest.h"

namespace scanclean {
namespace {

TEST(MemoryTest, ZeroKeepsTheAllocatorsPolicy) { EXPECT_FALSE(KeepFreedMemory(0)); }

#if defined(__GLIBC__)
// With the policy a freed block of 16 MiB stays in the heap for the next allocation (glibc's
// default maps such a block afresh and returns it to the system on free).
TEST(MemoryTest, FreedLargeBlocksStayForReuse) {
  ASSERT_TRUE(KeepFreedMemory(std::size_t{64} << 20));
  constexpr std::size_t kBlock = std::size_t{16} << 20;
  const std::size_t mapped_before = mallinfo2().hblkhd;
  char* block = static_cast<char*>(std::malloc(kBlock));
  ASSERT_NE(block, nullptr);
  std::memset(block, 1, kBlock);
  EXPECT_EQ(mallinfo2().hblkhd, mapped_before) << "the block was mapped, not taken from the heap";
  std::free(block);
  EXPECT_GE(mallinfo2().fordblks, kBlock) << "the freed block went back to the system";
}
#endif

TEST(MemoryTest, SmallOrMissingBuffersGetNoAdvice) {
  EXPECT_FALSE(AdviseHugePages(nullptr, std::size_t{64} << 20));
  static char small[std::size_t{1} << 20];
  EXPECT_FALSE(AdviseHugePages(small, sizeof small));
}

#if defined(__linux__)
// The VmFlags of the mapping of /proc/self/smaps that holds `address` ("" when none).
std::string VmFlagsAt(std::uintptr_t address) {
  std::ifstream smaps("/proc/self/smaps");
  std::string line;
  bool inside = false;
  while (std::getline(smaps, line)) {
    std::uintptr_t lo = 0, hi = 0;
    char dash = 0;
    std::istringstream range(line);
    if (range >> std::hex >> lo >> dash >> hi && dash == '-') {
      inside = lo <= address && address < hi;
    } else if (inside && line.rfind("VmFlags:", 0) == 0) {
      return line;
    }
  }
  return "";
}

// Where the system has transparent huge pages, a large buffer's whole 2 MiB pages are marked
// for them (the "hg" flag of its mapping).
TEST(MemoryTest, LargeBuffersAreAdvisedHugePages) {
  if (!std::ifstream("/sys/kernel/mm/transparent_hugepage/enabled")) {
    GTEST_SKIP() << "no transparent huge pages on this system";
  }
  constexpr std::size_t kBytes = std::size_t{16} << 20;
  char* block = static_cast<char*>(std::malloc(kBytes));
  ASSERT_NE(block, nullptr);
  ASSERT_TRUE(AdviseHugePages(block, kBytes));
  const std::uintptr_t inside =
      (reinterpret_cast<std::uintptr_t>(block) + (std::uintptr_t{4} << 20)) &
      ~((std::uintptr_t{2} << 20) - 1);
  EXPECT_NE(VmFlagsAt(inside).find(" hg"), std::string::npos) << VmFlagsAt(inside);
  std::memset(block, 1, kBytes);
  std::free(block);
}
#endif

// Resident memory grows by what a buffer written in full holds.
TEST(MemoryTest, ResidentMemoryCountsWrittenPages) {
  const std::size_t before = ResidentMemoryBytes();
  ASSERT_GT(before, std::size_t{1} << 20);  // a running test binary holds more than 1 MiB
  std::vector<char> buffer(std::size_t{64} << 20);
  for (std::size_t i = 0; i < buffer.size(); i += 4096) buffer[i] = static_cast<char>(i);
  EXPECT_GE(ResidentMemoryBytes(), before + (std::size_t{48} << 20));
  EXPECT_NE(buffer[4096], 1);  // the buffer stays live
}

}  // namespace
}  // namespace scanclean
