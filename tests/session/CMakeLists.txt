# Session layer tests: versions, history, delta log, subscribers, selections, the SQLite store
# (persistence, recovery, compaction, corruption) and the manager.
scanclean_test(session_test
  SOURCES
    session_test.cc
    isolation_test.cc
    store_test.cc
    manager_test.cc
    codec_test.cc
    outlier_cache_test.cc
  LIBS scanclean_session SQLite::SQLite3)
