#include "server/core/memory.h"

#include <cstdlib>
#include <cstring>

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

}  // namespace
}  // namespace scanclean
