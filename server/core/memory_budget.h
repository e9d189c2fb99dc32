// One memory budget for the process (DESIGN.md §7): work that allocates much (uploads, sample
// scans, tools, downloads, watch snapshots, the sessions themselves) reserves what it will use
// before it allocates, and is refused with ResourceExhausted, naming the need and the limit,
// when the budget does not have it.
//
// A tool reaches the budget through the Interrupter it already receives:
//
//   absl::StatusOr<MemoryReservation> grid =
//       ReserveMemory(interrupter, bytes, "fill_holes: the narrow-band grid");
//   if (!grid.ok()) return grid.status();  // ResourceExhausted: "... needs 812.0 MiB ..."
//   ... allocate and use the grid; the reservation returns its bytes when it goes out of scope.
//
// A null interrupter, or one without a budget (the CLI, tests), reserves from nothing and
// never refuses.
#ifndef SCANCLEAN_SERVER_CORE_MEMORY_BUDGET_H_
#define SCANCLEAN_SERVER_CORE_MEMORY_BUDGET_H_

#include <atomic>
#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "server/core/interrupter.h"

namespace scanclean {

class MemoryBudget;

// Bytes held from a MemoryBudget; given back when the reservation is destroyed, released or
// shrunk. Move-only. A default-constructed reservation (or one from a null budget) holds
// nothing and its Grow/Resize always succeed. Not thread-safe itself (one owner); the budget
// it draws from is.
class MemoryReservation {
 public:
  MemoryReservation() = default;
  ~MemoryReservation() { Release(); }
  MemoryReservation(MemoryReservation&& other) noexcept;
  MemoryReservation& operator=(MemoryReservation&& other) noexcept;
  MemoryReservation(const MemoryReservation&) = delete;
  MemoryReservation& operator=(const MemoryReservation&) = delete;

  std::size_t bytes() const { return bytes_; }
  // Reserves `more` bytes on top; ResourceExhausted (nothing changed) when they are not there.
  absl::Status Grow(std::size_t more, std::string_view what);
  // Grows or shrinks to `bytes`; growing can fail as Grow does.
  absl::Status Resize(std::size_t bytes, std::string_view what);
  // Grows or shrinks to `bytes` even past the limit: for memory that is in use already (a
  // committed session's state). Later reservations then fail until it is given back.
  void ForceResize(std::size_t bytes);
  // Gives every byte back.
  void Release();

 private:
  friend class MemoryBudget;
  MemoryReservation(MemoryBudget* budget, std::size_t bytes) : budget_(budget), bytes_(bytes) {}

  MemoryBudget* budget_ = nullptr;  // null: holds nothing
  std::size_t bytes_ = 0;
};

// A limit in bytes and the bytes reserved against it. Thread-safe and lock-free; must outlive
// every reservation drawn from it.
class MemoryBudget {
 public:
  // `limit_bytes` 0 means no limit (every reservation succeeds; use is still counted).
  // `source` names where the limit comes from in refusals, e.g. "--max-memory-mib".
  explicit MemoryBudget(std::size_t limit_bytes, std::string source = "the memory budget");
  MemoryBudget(const MemoryBudget&) = delete;
  MemoryBudget& operator=(const MemoryBudget&) = delete;

  // ResourceExhausted "<what>: needs N MiB of memory, M MiB of the L MiB budget are free
  // (<source>)" when `bytes` do not fit under the limit; nothing is reserved then.
  absl::StatusOr<MemoryReservation> Reserve(std::size_t bytes, std::string_view what);
  // Reserves `bytes` even past the limit (see MemoryReservation::ForceResize).
  MemoryReservation ReserveForced(std::size_t bytes);

  std::size_t limit_bytes() const { return limit_; }
  bool limited() const { return limit_ != 0; }
  std::size_t used_bytes() const { return used_.load(std::memory_order_relaxed); }
  // Bytes still free under the limit (SIZE_MAX without a limit).
  std::size_t available_bytes() const;
  // The most bytes ever reserved at once.
  std::size_t peak_bytes() const { return peak_.load(std::memory_order_relaxed); }
  // Reservations refused so far.
  std::uint64_t refusals() const { return refusals_.load(std::memory_order_relaxed); }
  const std::string& source() const { return source_; }

  // The refusal message for a need of `bytes` (also used by callers that check a need
  // against the limit before reserving, e.g. a size that can never fit).
  absl::Status Exhausted(std::size_t bytes, std::string_view what) const;

 private:
  friend class MemoryReservation;
  bool TryAdd(std::size_t bytes);
  void Add(std::size_t bytes);
  void Sub(std::size_t bytes) { used_.fetch_sub(bytes, std::memory_order_relaxed); }
  void NotePeak(std::size_t used);

  const std::size_t limit_;
  const std::string source_;
  std::atomic<std::size_t> used_{0};
  std::atomic<std::size_t> peak_{0};
  mutable std::atomic<std::uint64_t> refusals_{0};
};

// Reserves from `budget`; a null budget gives an empty reservation that never refuses.
absl::StatusOr<MemoryReservation> ReserveMemory(MemoryBudget* budget, std::size_t bytes,
                                                std::string_view what);
// Reserves from the budget of `interrupter` (see Interrupter::memory_budget); null or no
// budget: an empty reservation that never refuses.
absl::StatusOr<MemoryReservation> ReserveMemory(const Interrupter* interrupter, std::size_t bytes,
                                                std::string_view what);

// `count * each`, saturating at SIZE_MAX (so that an absurd count is refused, not wrapped).
std::size_t SaturatingBytes(std::uint64_t count, std::size_t each);

// --- The machine's memory -----------------------------------------------------------------

// The memory this process may use and where that figure comes from.
struct MachineMemory {
  std::size_t bytes = 0;  // 0 when unknown
  std::string source;     // "cgroup v2 memory.max", "cgroup v1 memory.limit_in_bytes",
                          // "physical memory"
};

// The cgroup memory limit of this process (v2 memory.max, else v1 memory.limit_in_bytes, the
// lowest along the cgroup's ancestors) when there is one below the physical memory, else the
// physical memory (sysconf). Linux; elsewhere the physical memory or unknown. `root` is put
// in front of every path read (/proc/self/mountinfo, /proc/self/cgroup, the cgroup mounts),
// for tests over a fake tree.
MachineMemory DetectMachineMemory(const std::string& root = "");

// The default budget for `machine`: the machine's memory minus a margin for what the budget
// does not count (the program, thread stacks, gRPC's buffers, allocator slack) of 10 % and at
// least 256 MiB, but never below half the machine's memory. 0 when the machine is unknown.
std::size_t DefaultMemoryBudgetBytes(const MachineMemory& machine);

// "12.3 MiB" (one decimal; for messages).
std::string FormatMiB(std::size_t bytes);

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_MEMORY_BUDGET_H_
