# Service tests: a real server on 127.0.0.1:0 in the test process, real stubs.
find_package(Protobuf REQUIRED)
find_package(gRPC CONFIG REQUIRED)

scanclean_test(service_test
  SOURCES service_test.cc
  LIBS scanclean_service scanclean_client scanclean_session scanclean_core)

scanclean_test(presence_service_test
  SOURCES presence_service_test.cc
  LIBS scanclean_service scanclean_client scanclean_session scanclean_core)

# Sessions isolated from each other (a long tool delays no other session; the server's tool
# time limit).
scanclean_test(isolation_test
  SOURCES isolation_test.cc
  LIBS scanclean_service scanclean_client scanclean_session scanclean_core)

# 16 editors and 16 watchers on one session, late joiners and a stalled watcher among them.
scanclean_test(concurrency_test
  SOURCES concurrency_test.cc
  LIBS scanclean_service scanclean_client scanclean_session scanclean_core)

scanclean_test(outliers_service_test
  SOURCES outliers_service_test.cc
  LIBS scanclean_service scanclean_client scanclean_session scanclean_core)

# Authentication and roles: TLS (certificates made by openssl at test time), bearer tokens,
# client certificates, every role against every RPC.
scanclean_test(auth_test
  SOURCES auth_test.cc
  LIBS scanclean_service scanclean_client scanclean_session scanclean_core)

# Retries by request_id (Apply, Edit, Undo, Redo answered again, not applied again) and
# deleting a session (its watch streams end, its Edit streams let go of it).
scanclean_test(retry_delete_test
  SOURCES retry_delete_test.cc
  LIBS scanclean_service scanclean_client scanclean_session scanclean_core)

# ListSessions in pages (many sessions, deletions between pages, bad tokens).
scanclean_test(list_sessions_test
  SOURCES list_sessions_test.cc
  LIBS scanclean_service scanclean_client scanclean_session scanclean_core)

# The metrics endpoint's text (latency windows, the exposition format).
scanclean_test(metrics_test
  SOURCES metrics_test.cc
  LIBS scanclean_service scanclean_session scanclean_core)
