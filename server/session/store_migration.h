// Migration from the single-file store of earlier versions to one file per session.
#ifndef SCANCLEAN_SERVER_SESSION_STORE_MIGRATION_H_
#define SCANCLEAN_SERVER_SESSION_STORE_MIGRATION_H_

#include <string>

#include "absl/status/status.h"
#include "server/session/session_store.h"

namespace scanclean::store {

// When `data_dir` holds `scanclean.db` (every session in one database, layout 1) and no
// `catalog.db`, copies each session's rows into a file of its own and writes the catalog,
// in `data_dir/migrating`, then moves them into place (the catalog last: the migration is
// done once it is there) and keeps the old file as `scanclean.db.migrated`. A migration cut
// short is started again. Nothing to do otherwise.
absl::Status MigrateSingleFileStore(const std::string& data_dir,
                                    const SessionStore::Options& options);

}  // namespace scanclean::store

#endif  // SCANCLEAN_SERVER_SESSION_STORE_MIGRATION_H_
