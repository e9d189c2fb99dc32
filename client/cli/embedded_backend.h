// The embedded backend: sessions live in this process over a SessionManager and its store
// under --data-dir, like SQLite next to a database server. Each command runs in a fresh
// process, so everything a later command needs (undo history, the selection) is in the store.
#ifndef SCANCLEAN_CLIENT_CLI_EMBEDDED_BACKEND_H_
#define SCANCLEAN_CLIENT_CLI_EMBEDDED_BACKEND_H_

#include <memory>
#include <string>

#include "absl/status/statusor.h"
#include "client/cli/backend.h"

namespace scanclean {
class SessionManager;
}

namespace scanclean::cli {

// Opens (creating if needed) the store in `data_dir`; empty keeps sessions in memory.
absl::StatusOr<std::unique_ptr<Backend>> OpenEmbeddedBackend(const std::string& data_dir);

}  // namespace scanclean::cli

#endif  // SCANCLEAN_CLIENT_CLI_EMBEDDED_BACKEND_H_
