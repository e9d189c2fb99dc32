#include "server/core/memory_budget.h"

#include <algorithm>
#include <charconv>
#include <cstdio>
#include <fstream>
#include <limits>
#include <sstream>
#include <utility>
#include <vector>

#if defined(__unix__)
#include <unistd.h>
#endif

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "server/core/status_util.h"

namespace scanclean {

// --- MemoryReservation ----------------------------------------------------------------------

MemoryReservation::MemoryReservation(MemoryReservation&& other) noexcept
    : budget_(std::exchange(other.budget_, nullptr)), bytes_(std::exchange(other.bytes_, 0)) {}

MemoryReservation& MemoryReservation::operator=(MemoryReservation&& other) noexcept {
  if (this != &other) {
    Release();
    budget_ = std::exchange(other.budget_, nullptr);
    bytes_ = std::exchange(other.bytes_, 0);
  }
  return *this;
}

absl::Status MemoryReservation::Grow(std::size_t more, std::string_view what) {
  if (more == 0) return absl::OkStatus();
  if (budget_ == nullptr) {
    bytes_ = bytes_ + std::min(more, std::numeric_limits<std::size_t>::max() - bytes_);
    return absl::OkStatus();
  }
  if (!budget_->TryAdd(more)) return budget_->Exhausted(more, what);
  bytes_ += more;
  return absl::OkStatus();
}

absl::Status MemoryReservation::Resize(std::size_t bytes, std::string_view what) {
  if (bytes >= bytes_) return Grow(bytes - bytes_, what);
  if (budget_ != nullptr) budget_->Sub(bytes_ - bytes);
  bytes_ = bytes;
  return absl::OkStatus();
}

void MemoryReservation::ForceResize(std::size_t bytes) {
  if (budget_ != nullptr) {
    if (bytes > bytes_) {
      budget_->Add(bytes - bytes_);
    } else {
      budget_->Sub(bytes_ - bytes);
    }
  }
  bytes_ = bytes;
}

void MemoryReservation::Release() {
  if (budget_ != nullptr && bytes_ != 0) budget_->Sub(bytes_);
  bytes_ = 0;
}

// --- MemoryBudget ---------------------------------------------------------------------------

MemoryBudget::MemoryBudget(std::size_t limit_bytes, std::string source)
    : limit_(limit_bytes), source_(std::move(source)) {}

std::size_t MemoryBudget::available_bytes() const {
  if (limit_ == 0) return std::numeric_limits<std::size_t>::max();
  const std::size_t used = used_bytes();
  return used >= limit_ ? 0 : limit_ - used;
}

void MemoryBudget::NotePeak(std::size_t used) {
  std::size_t peak = peak_.load(std::memory_order_relaxed);
  while (used > peak && !peak_.compare_exchange_weak(peak, used, std::memory_order_relaxed)) {
  }
}

bool MemoryBudget::TryAdd(std::size_t bytes) {
  std::size_t used = used_.load(std::memory_order_relaxed);
  for (;;) {
    if (limit_ != 0 && (bytes > limit_ || used > limit_ - bytes)) {
      refusals_.fetch_add(1, std::memory_order_relaxed);
      return false;
    }
    if (limit_ == 0 && bytes > std::numeric_limits<std::size_t>::max() - used) return false;
    if (used_.compare_exchange_weak(used, used + bytes, std::memory_order_relaxed)) break;
  }
  NotePeak(used + bytes);
  return true;
}

void MemoryBudget::Add(std::size_t bytes) {
  const std::size_t used = used_.fetch_add(bytes, std::memory_order_relaxed) + bytes;
  NotePeak(used);
}

absl::StatusOr<MemoryReservation> MemoryBudget::Reserve(std::size_t bytes, std::string_view what) {
  if (!TryAdd(bytes)) return Exhausted(bytes, what);
  return MemoryReservation(this, bytes);
}

MemoryReservation MemoryBudget::ReserveForced(std::size_t bytes) {
  Add(bytes);
  return MemoryReservation(this, bytes);
}

absl::Status MemoryBudget::Exhausted(std::size_t bytes, std::string_view what) const {
  if (limit_ == 0) {
    return absl::ResourceExhaustedError(
        absl::StrCat(AbslView(what), ": needs ", FormatMiB(bytes), " of memory, more than exists"));
  }
  const std::size_t used = used_bytes();
  const std::size_t free_bytes = used >= limit_ ? 0 : limit_ - used;
  return absl::ResourceExhaustedError(absl::StrCat(
      AbslView(what), ": needs ", FormatMiB(bytes), " of memory; ", FormatMiB(free_bytes),
      " of the ", FormatMiB(limit_), " memory budget are free (", source_, ")"));
}

absl::StatusOr<MemoryReservation> ReserveMemory(MemoryBudget* budget, std::size_t bytes,
                                                std::string_view what) {
  if (budget == nullptr) return MemoryReservation();
  return budget->Reserve(bytes, what);
}

absl::StatusOr<MemoryReservation> ReserveMemory(const Interrupter* interrupter, std::size_t bytes,
                                                std::string_view what) {
  return ReserveMemory(interrupter == nullptr ? nullptr : interrupter->memory_budget(), bytes,
                       what);
}

std::size_t SaturatingBytes(std::uint64_t count, std::size_t each) {
  constexpr std::size_t kMax = std::numeric_limits<std::size_t>::max();
  if (each != 0 && count > kMax / each) return kMax;
  return static_cast<std::size_t>(count) * each;
}

std::string FormatMiB(std::size_t bytes) {
  return absl::StrFormat("%.1f MiB", static_cast<double>(bytes) / (1024.0 * 1024.0));
}

// --- The machine's memory -------------------------------------------------------------------

namespace {

// The first line of `path` as a byte count ("max" and unreadable files: nullopt-like 0).
std::size_t ReadLimitFile(const std::string& path) {
  std::ifstream in(path);
  std::string text;
  if (!(in >> text) || text == "max") return 0;
  std::uint64_t value = 0;
  const auto [end, ec] = std::from_chars(text.data(), text.data() + text.size(), value);
  if (ec != std::errc() || end != text.data() + text.size()) return 0;
  return static_cast<std::size_t>(
      std::min<std::uint64_t>(value, std::numeric_limits<std::size_t>::max()));
}

struct CgroupMount {
  std::string root;         // the cgroup path the mount shows at its top
  std::string mount_point;  // where it is mounted
};

// Mounts of the cgroup v2 hierarchy (`v2`) or of the v1 hierarchy holding the memory
// controller, from /proc/self/mountinfo.
std::vector<CgroupMount> CgroupMounts(const std::string& root, bool v2) {
  std::vector<CgroupMount> mounts;
  std::ifstream in(root + "/proc/self/mountinfo");
  std::string line;
  while (std::getline(in, line)) {
    std::istringstream fields(line);
    std::string id, parent, device, top, mount_point, options, word;
    if (!(fields >> id >> parent >> device >> top >> mount_point >> options)) continue;
    while (fields >> word && word != "-") {
    }
    std::string type, source, super_options;
    if (!(fields >> type >> source >> super_options)) continue;
    if (v2 ? type == "cgroup2"
           : type == "cgroup" &&
                 ("," + super_options + ",").find(",memory,") != std::string::npos) {
      mounts.push_back({top, root + mount_point});
    }
  }
  return mounts;
}

// The process's cgroup path in the v2 hierarchy (`v2`) or in the v1 memory hierarchy, from
// /proc/self/cgroup; empty when absent.
std::string OwnCgroup(const std::string& root, bool v2) {
  std::ifstream in(root + "/proc/self/cgroup");
  std::string line;
  while (std::getline(in, line)) {
    const std::size_t first = line.find(':');
    const std::size_t second = first == std::string::npos ? first : line.find(':', first + 1);
    if (second == std::string::npos) continue;
    const std::string controllers = line.substr(first + 1, second - first - 1);
    const bool match = v2 ? line.substr(0, first) == "0" && controllers.empty()
                          : ("," + controllers + ",").find(",memory,") != std::string::npos;
    if (match) return line.substr(second + 1);
  }
  return "";
}

// The lowest limit in `file` along the process's cgroup and its ancestors (0: none).
std::size_t CgroupLimit(const std::string& root, bool v2, const std::string& file) {
  const std::string own = OwnCgroup(root, v2);
  if (own.empty()) return 0;
  std::size_t lowest = 0;
  for (const CgroupMount& mount : CgroupMounts(root, v2)) {
    // The process's cgroup relative to what the mount shows at its top.
    std::string relative = own;
    if (mount.root != "/") {
      if (own.rfind(mount.root, 0) != 0) continue;
      relative = own.substr(mount.root.size());
    }
    for (;;) {
      const std::size_t limit = ReadLimitFile(mount.mount_point + relative + "/" + file);
      if (limit != 0) lowest = lowest == 0 ? limit : std::min(lowest, limit);
      if (relative.empty() || relative == "/") break;
      const std::size_t slash = relative.rfind('/');
      relative = slash == std::string::npos ? "" : relative.substr(0, slash);
    }
  }
  return lowest;
}

std::size_t PhysicalMemory() {
#if defined(_SC_PHYS_PAGES) && defined(_SC_PAGESIZE)
  const long pages = sysconf(_SC_PHYS_PAGES);
  const long page = sysconf(_SC_PAGESIZE);
  if (pages > 0 && page > 0) return SaturatingBytes(pages, static_cast<std::size_t>(page));
#endif
  return 0;
}

}  // namespace

MachineMemory DetectMachineMemory(const std::string& root) {
  MachineMemory machine;
  machine.bytes = PhysicalMemory();
  machine.source = "physical memory";
  // A cgroup "limit" at or above the physical memory (v1 shows 2^63 - 4096 for none) is none.
  const auto consider = [&](std::size_t limit, const char* source) {
    if (limit != 0 && (machine.bytes == 0 || limit < machine.bytes)) {
      machine.bytes = limit;
      machine.source = source;
    }
  };
  consider(CgroupLimit(root, /*v2=*/true, "memory.max"), "cgroup v2 memory.max");
  consider(CgroupLimit(root, /*v2=*/false, "memory.limit_in_bytes"),
           "cgroup v1 memory.limit_in_bytes");
  return machine;
}

std::size_t DefaultMemoryBudgetBytes(const MachineMemory& machine) {
  if (machine.bytes == 0) return 0;
  constexpr std::size_t kMinMargin = std::size_t{256} << 20;
  const std::size_t margin = std::min(std::max(machine.bytes / 10, kMinMargin), machine.bytes / 2);
  return machine.bytes - margin;
}

}  // namespace scanclean
