// How the tools' large buffers get their memory: the C library allocator's process-wide
// policy, and huge pages for single buffers.
#ifndef SCANCLEAN_SERVER_CORE_MEMORY_H_
#define SCANCLEAN_SERVER_CORE_MEMORY_H_

#include <cstddef>

namespace scanclean {

// The amount KeepFreedMemory keeps by default (the server's --keep-free-mib): a tool call over
// a million points allocates and frees a few hundred MiB.
inline constexpr std::size_t kDefaultKeptFreeBytes = std::size_t{512} << 20;

// Serves allocations of up to `bytes` from the allocator's heap instead of fresh memory
// mappings, and keeps up to `bytes` of freed heap memory for reuse instead of returning it to
// the system at once (glibc's M_MMAP_THRESHOLD and M_TRIM_THRESHOLD). Without it every large
// buffer of a tool call (the MLS surface and its grid, the projections, the edit) is a fresh
// mapping whose pages fault in one by one on first use: on a virtual machine that is about a
// fifth of a 1M-point smoothing. The cost: the process keeps up to `bytes` it no longer uses.
// 0 leaves the allocator's own policy. Call once at startup, before threads allocate. Returns
// whether the policy was applied (false on other C libraries, or for 0).
bool KeepFreedMemory(std::size_t bytes = kDefaultKeptFreeBytes);

// Asks the system to back the whole 2 MiB pages within [data, data + bytes) with transparent
// huge pages (Linux madvise MADV_HUGEPAGE; the system's "madvise" mode honours it), so that a
// large buffer written for the first time takes one page fault per 2 MiB instead of one per
// 4 KiB (on a virtual machine a 4 KiB fault costs microseconds: a 32 MiB column written by one
// thread would spend tens of milliseconds in them). Call before the buffer is first written;
// buffers below 4 MiB are left alone. Returns whether the advice was given.
bool AdviseHugePages(const void* data, std::size_t bytes);

// Resident memory of this process, bytes (Linux /proc/self/statm; 0 where it cannot be read).
std::size_t ResidentMemoryBytes();

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_MEMORY_H_
