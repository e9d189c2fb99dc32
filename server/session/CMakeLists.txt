# scanclean_session: the only mutator of sessions (history, delta log, subscribers) and the
# SQLite store. The only layer below the service that logs (spdlog).
find_path(XXHASH_INCLUDE_DIR xxhash.h REQUIRED)
find_library(XXHASH_LIBRARY xxhash REQUIRED)

scanclean_library(scanclean_session
  SOURCES
    delta_codec.cc
    outlier_cache.cc
    session.cc
    session_manager.cc
    sqlite_db.cc
    store_format.cc
    catalog.cc
    session_store.cc
    session_store_snapshot.cc
    session_store_load.cc
    store_maintenance.cc
    store_migration.cc
  PUBLIC
    scanclean_core scanclean_tools absl::status absl::statusor
  PRIVATE
    SQLite::SQLite3 spdlog::spdlog absl::strings absl::str_format ${XXHASH_LIBRARY}
)
target_include_directories(scanclean_session PRIVATE ${XXHASH_INCLUDE_DIR})
