#include "server/core/memory_budget.h"

#include <atomic>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <limits>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "gtest/gtest.h"
#include "server/core/interrupter.h"
#include "tests/temp_dir.h"

namespace scanclean {
namespace {

constexpr std::size_t kMiB = std::size_t{1} << 20;

TEST(MemoryBudgetTest, ReservationsHoldTheirBytesUntilDestroyed) {
  MemoryBudget budget(100 * kMiB);
  {
    absl::StatusOr<MemoryReservation> a = budget.Reserve(60 * kMiB, "a");
    ASSERT_TRUE(a.ok()) << a.status();
    EXPECT_EQ(a->bytes(), 60 * kMiB);
    EXPECT_EQ(budget.used_bytes(), 60 * kMiB);
    EXPECT_EQ(budget.available_bytes(), 40 * kMiB);
    absl::StatusOr<MemoryReservation> b = budget.Reserve(40 * kMiB, "b");
    ASSERT_TRUE(b.ok()) << b.status();
    EXPECT_EQ(budget.used_bytes(), 100 * kMiB);
    EXPECT_EQ(budget.available_bytes(), 0u);
  }
  EXPECT_EQ(budget.used_bytes(), 0u);
  EXPECT_EQ(budget.peak_bytes(), 100 * kMiB);
}

TEST(MemoryBudgetTest, RefusalNamesTheNeedTheFreeBytesAndTheLimit) {
  MemoryBudget budget(100 * kMiB, "--max-memory-mib");
  absl::StatusOr<MemoryReservation> held = budget.Reserve(70 * kMiB, "held");
  ASSERT_TRUE(held.ok());
  absl::StatusOr<MemoryReservation> refused = budget.Reserve(31 * kMiB, "upload 'scan.xyz'");
  ASSERT_FALSE(refused.ok());
  EXPECT_EQ(refused.status().code(), absl::StatusCode::kResourceExhausted);
  const std::string message(refused.status().message());
  EXPECT_NE(message.find("upload 'scan.xyz'"), std::string::npos) << message;
  EXPECT_NE(message.find("needs 31.0 MiB"), std::string::npos) << message;
  EXPECT_NE(message.find("30.0 MiB of the 100.0 MiB"), std::string::npos) << message;
  EXPECT_NE(message.find("--max-memory-mib"), std::string::npos) << message;
  EXPECT_EQ(budget.used_bytes(), 70 * kMiB) << "a refusal reserves nothing";
  EXPECT_EQ(budget.refusals(), 1u);
}

TEST(MemoryBudgetTest, AbsurdNeedsAreRefusedNotWrapped) {
  MemoryBudget budget(100 * kMiB);
  absl::StatusOr<MemoryReservation> held = budget.Reserve(1, "one byte");
  ASSERT_TRUE(held.ok());
  EXPECT_FALSE(budget.Reserve(std::numeric_limits<std::size_t>::max(), "all").ok());
  EXPECT_FALSE(held->Grow(std::numeric_limits<std::size_t>::max(), "all").ok());
  EXPECT_EQ(budget.used_bytes(), 1u);
  EXPECT_EQ(SaturatingBytes(std::uint64_t{1} << 62, 16), std::numeric_limits<std::size_t>::max());
  EXPECT_EQ(SaturatingBytes(1000, 24), 24000u);
}

TEST(MemoryBudgetTest, GrowResizeAndForceResize) {
  MemoryBudget budget(100 * kMiB);
  absl::StatusOr<MemoryReservation> r = budget.Reserve(10 * kMiB, "r");
  ASSERT_TRUE(r.ok());
  EXPECT_TRUE(r->Grow(50 * kMiB, "grow").ok());
  EXPECT_EQ(budget.used_bytes(), 60 * kMiB);
  EXPECT_FALSE(r->Grow(41 * kMiB, "too much").ok());
  EXPECT_EQ(r->bytes(), 60 * kMiB) << "a failed Grow changes nothing";
  EXPECT_TRUE(r->Resize(20 * kMiB, "shrink").ok());
  EXPECT_EQ(budget.used_bytes(), 20 * kMiB);
  EXPECT_FALSE(r->Resize(101 * kMiB, "over").ok());
  EXPECT_EQ(budget.used_bytes(), 20 * kMiB);
  r->ForceResize(150 * kMiB);  // what exists already may exceed the limit
  EXPECT_EQ(budget.used_bytes(), 150 * kMiB);
  EXPECT_EQ(budget.available_bytes(), 0u);
  EXPECT_FALSE(budget.Reserve(1, "more").ok()) << "nothing fits while over the limit";
  r->ForceResize(5 * kMiB);
  EXPECT_EQ(budget.used_bytes(), 5 * kMiB);
  r->Release();
  EXPECT_EQ(budget.used_bytes(), 0u);
  EXPECT_EQ(r->bytes(), 0u);
}

TEST(MemoryBudgetTest, MovedReservationsGiveBackOnce) {
  MemoryBudget budget(100 * kMiB);
  MemoryReservation outer;
  {
    absl::StatusOr<MemoryReservation> r = budget.Reserve(30 * kMiB, "r");
    ASSERT_TRUE(r.ok());
    MemoryReservation moved(std::move(*r));
    EXPECT_EQ(r->bytes(), 0u);
    outer = std::move(moved);
  }
  EXPECT_EQ(budget.used_bytes(), 30 * kMiB);
  absl::StatusOr<MemoryReservation> other = budget.Reserve(10 * kMiB, "other");
  ASSERT_TRUE(other.ok());
  outer = std::move(*other);  // gives back the 30 MiB it held
  EXPECT_EQ(budget.used_bytes(), 10 * kMiB);
  outer = MemoryReservation();
  EXPECT_EQ(budget.used_bytes(), 0u);
}

TEST(MemoryBudgetTest, NoLimitNeverRefusesButCounts) {
  MemoryBudget budget(0);
  EXPECT_FALSE(budget.limited());
  absl::StatusOr<MemoryReservation> r = budget.Reserve(std::size_t{1} << 50, "huge");
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(budget.used_bytes(), std::size_t{1} << 50);
}

TEST(MemoryBudgetTest, ToolsReachTheBudgetThroughTheirInterrupter) {
  MemoryBudget budget(10 * kMiB, "--max-memory-mib");
  Interrupter with_budget;
  with_budget.set_memory_budget(&budget);
  absl::StatusOr<MemoryReservation> ok = ReserveMemory(&with_budget, 8 * kMiB, "tool grid");
  ASSERT_TRUE(ok.ok());
  EXPECT_EQ(budget.used_bytes(), 8 * kMiB);
  absl::StatusOr<MemoryReservation> refused = ReserveMemory(&with_budget, 4 * kMiB, "tool grid");
  ASSERT_FALSE(refused.ok());
  EXPECT_EQ(refused.status().code(), absl::StatusCode::kResourceExhausted);

  // Without an interrupter or without a budget nothing is ever refused or counted.
  Interrupter without;
  EXPECT_TRUE(ReserveMemory(&without, std::size_t{1} << 50, "x").ok());
  EXPECT_TRUE(
      ReserveMemory(static_cast<const Interrupter*>(nullptr), std::size_t{1} << 50, "x").ok());
  absl::StatusOr<MemoryReservation> empty =
      ReserveMemory(static_cast<MemoryBudget*>(nullptr), 5, "x");
  ASSERT_TRUE(empty.ok());
  EXPECT_TRUE(empty->Grow(std::size_t{1} << 50, "x").ok());
  EXPECT_EQ(budget.used_bytes(), 8 * kMiB);
}

// Many threads reserving and releasing at once never hold more than the limit together.
TEST(MemoryBudgetTest, ConcurrentReservationsStayUnderTheLimit) {
  MemoryBudget budget(64 * kMiB);
  std::atomic<std::size_t> refused{0};
  std::vector<std::thread> threads;
  for (int t = 0; t < 8; ++t) {
    threads.emplace_back([&, t] {
      for (int i = 0; i < 2000; ++i) {
        absl::StatusOr<MemoryReservation> r =
            budget.Reserve(static_cast<std::size_t>((t * 7 + i) % 13 + 1) * kMiB, "worker");
        if (!r.ok()) {
          refused.fetch_add(1);
          continue;
        }
        if (!r->Grow(kMiB, "worker more").ok()) refused.fetch_add(1);
      }
    });
  }
  for (std::thread& t : threads) t.join();
  EXPECT_EQ(budget.used_bytes(), 0u);
  EXPECT_LE(budget.peak_bytes(), 64 * kMiB);
  EXPECT_EQ(budget.refusals(), refused.load());
}

TEST(MemoryBudgetTest, DefaultKeepsAMarginBelowTheMachine) {
  constexpr std::size_t kGiB = std::size_t{1} << 30;
  // 10 % of a 3 GiB container.
  EXPECT_EQ(DefaultMemoryBudgetBytes({3 * kGiB, "cgroup"}), 3 * kGiB - 3 * kGiB / 10);
  // At least 256 MiB ...
  EXPECT_EQ(DefaultMemoryBudgetBytes({kGiB, "cgroup"}), kGiB - 256 * kMiB);
  // ... but never more than half.
  EXPECT_EQ(DefaultMemoryBudgetBytes({256 * kMiB, "cgroup"}), 128 * kMiB);
  EXPECT_EQ(DefaultMemoryBudgetBytes({0, "unknown"}), 0u);
}

TEST(MemoryBudgetTest, TheMachineHasMemory) {
  const MachineMemory machine = DetectMachineMemory();
#if defined(__linux__)
  EXPECT_GT(machine.bytes, 64 * kMiB) << machine.source;
  EXPECT_FALSE(machine.source.empty());
#endif
  EXPECT_LT(DefaultMemoryBudgetBytes(machine), machine.bytes + (machine.bytes == 0 ? 1 : 0));
}

void WriteFile(const std::filesystem::path& path, const std::string& text) {
  std::filesystem::create_directories(path.parent_path());
  std::ofstream(path) << text;
}

// A container whose cgroup v2 has a 3 GiB limit, mounted with the container's cgroup at its
// top (cgroup namespace): the limit of the process's own cgroup is found.
TEST(MemoryBudgetTest, FindsTheCgroupV2Limit) {
  const std::filesystem::path root = testing::FreshTempDir("cgroup_v2");
  WriteFile(root / "proc/self/mountinfo",
            "22 1 0:20 / /sys/fs/cgroup rw,nosuid - cgroup2 cgroup2 rw,nsdelegate\n");
  WriteFile(root / "proc/self/cgroup", "0::/app\n");
  WriteFile(root / "sys/fs/cgroup/app/memory.max", "3221225472\n");
  WriteFile(root / "sys/fs/cgroup/memory.max", "max\n");
  const MachineMemory machine = DetectMachineMemory(root.string());
  if (DetectMachineMemory().bytes <= (std::size_t{3} << 30)) GTEST_SKIP() << "a small machine";
  EXPECT_EQ(machine.bytes, std::size_t{3} << 30);
  EXPECT_EQ(machine.source, "cgroup v2 memory.max");
}

// cgroup v1: the lowest limit along the process's cgroup and its ancestors, the mount's top
// being a parent of the process's cgroup; 2^63 - 4096 means none.
TEST(MemoryBudgetTest, FindsTheLowestCgroupV1Limit) {
  const std::filesystem::path root = testing::FreshTempDir("cgroup_v1");
  WriteFile(root / "proc/self/mountinfo",
            "30 25 0:26 /pods /sys/fs/cgroup/memory rw - cgroup cgroup rw,memory\n"
            "31 25 0:27 / /sys/fs/cgroup/cpu rw - cgroup cgroup rw,cpu,cpuacct\n");
  WriteFile(root / "proc/self/cgroup", "9:cpu,cpuacct:/pods/a/b\n4:memory:/pods/a/b\n0::/\n");
  WriteFile(root / "sys/fs/cgroup/memory/a/b/memory.limit_in_bytes", "9223372036854771712\n");
  WriteFile(root / "sys/fs/cgroup/memory/a/memory.limit_in_bytes", "1073741824\n");
  WriteFile(root / "sys/fs/cgroup/memory/memory.limit_in_bytes", "2147483648\n");
  WriteFile(root / "sys/fs/cgroup/cpu/memory.limit_in_bytes", "1048576\n");  // not memory's
  if (DetectMachineMemory().bytes <= (std::size_t{1} << 30)) GTEST_SKIP() << "a small machine";
  const MachineMemory machine = DetectMachineMemory(root.string());
  EXPECT_EQ(machine.bytes, std::size_t{1} << 30);
  EXPECT_EQ(machine.source, "cgroup v1 memory.limit_in_bytes");
}

TEST(MemoryBudgetTest, NoCgroupMeansThePhysicalMemory) {
  const std::filesystem::path root = testing::FreshTempDir("no_cgroup");
  WriteFile(root / "proc/self/mountinfo", "");
  const MachineMemory machine = DetectMachineMemory(root.string());
  EXPECT_EQ(machine.source, "physical memory");
}

TEST(MemoryBudgetTest, FormatsMiB) {
  EXPECT_EQ(FormatMiB(0), "0.0 MiB");
  EXPECT_EQ(FormatMiB(3 * kMiB / 2), "1.5 MiB");
}

}  // namespace
}  // namespace scanclean
