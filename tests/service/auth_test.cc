// Authentication and roles end to end: a real server on 127.0.0.1 with TLS (certificates made by
// openssl for this process), bearer tokens and client certificates, real stubs; plus the token
// file parser and the client-name rules on their own.
#include "server/service/auth.h"

#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>

#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <map>
#include <memory>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "client/lib/connect.h"
#include "client/lib/session_handle.h"
#include "server/service/scanclean_service.h"
#include "server/service/tls.h"
#include "server/session/session_manager.h"
#include "tests/temp_dir.h"

namespace scanclean {
namespace {

using service::Authenticator;
using service::Caller;
using service::Role;
using service::TokenTable;

// --- The tokens file -------------------------------------------------------------------------

TEST(TokenTableTest, ParsesEntriesCommentsAndCertificateRules) {
  absl::StatusOr<TokenTable> table = TokenTable::Parse(
      "# team tokens\n"
      "\n"
      "   # indented comment\n"
      "v1ewer-token-aaaaaaaa viewer vera\n"
      "editor-token-bbbbbbbb\teditor alice@example.org  team-*   # alice's scans\n"
      "admin-token-cccccccc admin root\r\n"
      "cert editor carol\n");
  ASSERT_TRUE(table.ok()) << table.status();
  ASSERT_EQ(table->entries().size(), 4u);
  EXPECT_EQ(table->tokens(), 3u);
  EXPECT_EQ(table->certificate_rules(), 1u);
  const service::TokenEntry* alice = table->FindToken("editor-token-bbbbbbbb");
  ASSERT_NE(alice, nullptr);
  EXPECT_EQ(alice->role, Role::kEditor);
  EXPECT_EQ(alice->identity, "alice@example.org");
  EXPECT_EQ(alice->session_pattern, "team-*");
  EXPECT_EQ(alice->line, 5);
  const service::TokenEntry* root = table->FindToken("admin-token-cccccccc");
  ASSERT_NE(root, nullptr);
  EXPECT_EQ(root->role, Role::kAdmin);
  EXPECT_EQ(root->session_pattern, "*");
  // Exact matches only: no prefix, no extension, no case folding, and "cert" is no token.
  EXPECT_EQ(table->FindToken("editor-token-bbbbbbb"), nullptr);
  EXPECT_EQ(table->FindToken("editor-token-bbbbbbbbb"), nullptr);
  EXPECT_EQ(table->FindToken("EDITOR-TOKEN-BBBBBBBB"), nullptr);
  EXPECT_EQ(table->FindToken("cert"), nullptr);
  EXPECT_EQ(table->FindToken(""), nullptr);
  const std::vector<std::string> carol = {"carol.example.org", "carol"};
  const service::TokenEntry* rule = table->FindCertificate(carol);
  ASSERT_NE(rule, nullptr);
  EXPECT_EQ(rule->identity, "carol");
  EXPECT_EQ(table->FindCertificate(std::vector<std::string>{"vera"}), nullptr);
}

TEST(TokenTableTest, RefusesBadLinesNamingTheLineButNeverTheToken) {
  const std::string good = "good-token-0123456789 viewer vera\ncert viewer vera\n";
  const struct {
    const char* text;
    const char* says;
  } cases[] = {
      {"short-token viewer vera\n", "shorter than 16"},
      {"token-with-a-#hash-xx viewer vera\n", "characters outside"},
      {"token-with-a-comma,xx viewer vera\n", "characters outside"},
      {"secret-token-0123456789 superuser vera\n", "viewer, editor or admin"},
      {"secret-token-0123456789 viewer vera/tab\n", "identity"},
      {"secret-token-0123456789 viewer\n", "expected TOKEN ROLE IDENTITY"},
      {"secret-token-0123456789 viewer vera a b\n", "more than four"},
      {"secret-token-0123456789 admin root team-*\n", "admin reaches every session"},
      {"good-token-0123456789 editor alice\n", "earlier line"},
      {"cert editor vera\n", "earlier line"},
  };
  for (const auto& c : cases) {
    absl::StatusOr<TokenTable> table = TokenTable::Parse(good + c.text);
    ASSERT_FALSE(table.ok()) << c.text;
    EXPECT_EQ(table.status().code(), absl::StatusCode::kInvalidArgument);
    const std::string message(table.status().message());
    EXPECT_NE(message.find("line 3"), std::string::npos) << message;
    EXPECT_NE(message.find(c.says), std::string::npos) << message;
    EXPECT_EQ(message.find("secret-token"), std::string::npos) << message;
    EXPECT_EQ(message.find("good-token"), std::string::npos) << message;
  }
  EXPECT_FALSE(TokenTable::Parse("").ok());
  EXPECT_FALSE(TokenTable::Parse("# only comments\n\n").ok());
  EXPECT_EQ(TokenTable::Load("/nonexistent/tokens").status().code(), absl::StatusCode::kNotFound);
}

TEST(CallerTest, ClientNamesAreTheIdentityOrItsSubClients) {
  Caller anonymous;
  anonymous.peer = "ipv4:127.0.0.1:4000";
  EXPECT_EQ(*anonymous.ClientFor(""), "ipv4:127.0.0.1:4000");
  EXPECT_EQ(*anonymous.ClientFor("alice"), "alice");  // without authentication, self-declared

  Caller mallory;
  mallory.authenticated = true;
  mallory.identity = "mallory";
  mallory.role = Role::kEditor;
  EXPECT_EQ(*mallory.ClientFor(""), "mallory");
  EXPECT_EQ(*mallory.ClientFor("mallory"), "mallory");
  EXPECT_EQ(*mallory.ClientFor("mallory/tab2"), "mallory/tab2");
  EXPECT_EQ(*mallory.ClientFor("tab2"), "mallory/tab2");
  EXPECT_EQ(*mallory.ClientFor("alice"), "mallory/alice");  // a label, never alice herself
  EXPECT_EQ(mallory.ClientFor("alice/tab2").status().code(), absl::StatusCode::kPermissionDenied);
  EXPECT_EQ(mallory.ClientFor("mallory2/x").status().code(), absl::StatusCode::kPermissionDenied);
  EXPECT_EQ(mallory.ClientFor("/x").status().code(), absl::StatusCode::kPermissionDenied);
  for (const char* bad : {"mallory/", "mallory/a/b", "a b", "tab\n2", "mallory/\x1b[0m"}) {
    EXPECT_EQ(mallory.ClientFor(bad).status().code(), absl::StatusCode::kInvalidArgument) << bad;
  }
  EXPECT_EQ(mallory.ClientFor(std::string(65, 'x')).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_TRUE(mallory.ClientFor(std::string(64, 'x')).ok());
}

TEST(CallerTest, RolesAndPatterns) {
  Caller pat;
  pat.authenticated = true;
  pat.identity = "pat";
  pat.role = Role::kViewer;
  pat.session_pattern = "team-*";
  EXPECT_TRUE(pat.CanSee("team-a"));
  EXPECT_FALSE(pat.CanSee("teamb"));
  EXPECT_FALSE(pat.CanSee("secret"));
  EXPECT_FALSE(pat.SeesEverySession());
  EXPECT_TRUE(pat.Require(Role::kViewer).ok());
  EXPECT_EQ(pat.Require(Role::kEditor).code(), absl::StatusCode::kPermissionDenied);
  pat.role = Role::kAdmin;  // an admin reaches every session
  EXPECT_TRUE(pat.CanSee("secret"));
  EXPECT_TRUE(pat.Require(Role::kAdmin).ok());
}

// --- A real server ---------------------------------------------------------------------------

// Certificates for this process, made once with the openssl command (EC P-256, one day): a CA,
// the server's certificate for localhost and 127.0.0.1, a client certificate for "carol" signed
// by the CA, and one for "eve" signed by a CA the server does not trust.
struct TestCerts {
  std::string ca, server_cert, server_key, carol_cert, carol_key, eve_cert, eve_key;
};

const TestCerts& Certs() {
  static const TestCerts* const certs = [] {
    const std::filesystem::path dir = testing::FreshTempDir("certs");
    const std::string d = dir.string();
    const std::string log = (dir / "openssl.log").string();
    auto run = [&](const std::string& command) {
      const std::string line = absl::StrCat("cd '", d, "' && ", command, " >>'", log, "' 2>&1");
      const int rc = std::system(line.c_str());
      if (rc != 0) {
        std::ifstream in(log);
        std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
        ADD_FAILURE() << "openssl (installed by scripts/bootstrap.sh) failed: " << command << "\n"
                      << text;
      }
    };
    const std::string key = "-newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes";
    for (const char* ca : {"ca", "other-ca"}) {
      run(absl::StrCat("openssl req -x509 ", key, " -keyout ", ca, ".key -out ", ca,
                       ".pem -days 1 -subj /CN=scanclean-test-", ca));
    }
    std::ofstream(dir / "server.ext") << "subjectAltName=DNS:localhost,IP:127.0.0.1\n";
    std::ofstream(dir / "carol.ext") << "subjectAltName=DNS:carol\n";
    std::ofstream(dir / "eve.ext") << "subjectAltName=DNS:carol\n";  // claims carol
    for (const auto& [name, ca] :
         {std::pair{"server", "ca"}, {"carol", "ca"}, {"eve", "other-ca"}}) {
      run(absl::StrCat("openssl req ", key, " -keyout ", name, ".key -out ", name,
                       ".csr -subj /CN=", name));
      run(absl::StrCat("openssl x509 -req -in ", name, ".csr -CA ", ca, ".pem -CAkey ", ca,
                       ".key -CAcreateserial -days 1 -out ", name, ".pem -extfile ", name, ".ext"));
    }
    auto* out = new TestCerts;
    out->ca = d + "/ca.pem";
    out->server_cert = d + "/server.pem";
    out->server_key = d + "/server.key";
    out->carol_cert = d + "/carol.pem";
    out->carol_key = d + "/carol.key";
    out->eve_cert = d + "/eve.pem";
    out->eve_key = d + "/eve.key";
    return out;
  }();
  return *certs;
}

constexpr char kViewerToken[] = "viewer-token-0123456789";
constexpr char kEditorToken[] = "editor-token-0123456789";
constexpr char kMalloryToken[] = "mallory-token-0123456789";
constexpr char kPatToken[] = "pat-token-0123456789abc";
constexpr char kAdminToken[] = "admin-token-0123456789";

std::string TokensText() {
  return absl::StrCat("# the test team\n", kViewerToken, " viewer vera\n", kEditorToken,
                      " editor alice\n", kMalloryToken, " editor mallory\n", kPatToken,
                      " editor pat team-*\n", kAdminToken, " admin root\n", "cert editor carol\n");
}

std::shared_ptr<const TokenTable> Tokens(const std::string& text) {
  absl::StatusOr<TokenTable> table = TokenTable::Parse(text);
  EXPECT_TRUE(table.ok()) << table.status();
  return std::make_shared<const TokenTable>(*std::move(table));
}

enum class Transport { kPlaintext, kTls, kMutualTls };

class AuthServer {
 public:
  explicit AuthServer(Transport transport, const std::string& tokens = TokensText())
      : transport_(transport), authenticator_(std::make_shared<Authenticator>(Tokens(tokens))) {
    auto manager = SessionManager::Open({});
    EXPECT_TRUE(manager.ok()) << manager.status();
    manager_ = std::move(*manager);
    service::ServiceOptions options;
    options.edit_threads = 2;
    options.io_threads = 1;
    options.authenticator = authenticator_;
    service_ = std::make_unique<service::ScanCleanService>(manager_.get(), options);
    service::ServerTlsFiles files;
    if (transport != Transport::kPlaintext) {
      files.cert_file = Certs().server_cert;
      files.key_file = Certs().server_key;
    }
    if (transport == Transport::kMutualTls) files.client_ca_file = Certs().ca;
    absl::StatusOr<std::shared_ptr<grpc::ServerCredentials>> credentials =
        service::MakeServerCredentials(files);
    EXPECT_TRUE(credentials.ok()) << credentials.status();
    grpc::ServerBuilder builder;
    builder.AddListeningPort("127.0.0.1:0", *credentials, &port_);
    builder.RegisterService(service_.get());
    server_ = builder.BuildAndStart();
    EXPECT_NE(server_, nullptr);
    EXPECT_NE(port_, 0);
  }
  ~AuthServer() {
    service_->BeginShutdown();
    server_->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(5));
    service_->Stop();
  }

  std::string target() const { return absl::StrCat("127.0.0.1:", port_); }
  // A channel with `token` (empty: none) and, for mutual TLS, a client certificate.
  std::shared_ptr<grpc::Channel> Channel(const std::string& token,
                                         const std::string& cert_name = "") const {
    client::ConnectOptions o;
    o.token = token;
    if (transport_ != Transport::kPlaintext) o.tls_ca_file = Certs().ca;
    if (cert_name == "carol") {
      o.tls_cert_file = Certs().carol_cert;
      o.tls_key_file = Certs().carol_key;
    } else if (cert_name == "eve") {
      o.tls_cert_file = Certs().eve_cert;
      o.tls_key_file = Certs().eve_key;
    }
    absl::StatusOr<std::shared_ptr<grpc::Channel>> channel = client::Connect(target(), o);
    EXPECT_TRUE(channel.ok()) << channel.status();
    return *channel;
  }
  SessionManager& manager() { return *manager_; }
  Authenticator& authenticator() { return *authenticator_; }

 private:
  Transport transport_;
  std::shared_ptr<Authenticator> authenticator_;
  std::unique_ptr<SessionManager> manager_;
  std::unique_ptr<service::ScanCleanService> service_;
  std::unique_ptr<grpc::Server> server_;
  int port_ = 0;
};

grpc::ClientContext* WithDeadline(grpc::ClientContext* context) {
  context->set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(30));
  return context;
}

// Every RPC once, each returning the call's status.
class Calls {
 public:
  explicit Calls(std::shared_ptr<grpc::Channel> channel)
      : stub_(v1::ScanClean::NewStub(std::move(channel))) {}

  grpc::Status List(v1::ListSessionsResponse* out = nullptr) {
    grpc::ClientContext c;
    v1::ListSessionsResponse response;
    grpc::Status s = stub_->ListSessions(WithDeadline(&c), {}, &response);
    if (out != nullptr) *out = response;
    return s;
  }
  grpc::Status Get(const std::string& session) {
    grpc::ClientContext c;
    v1::GetSessionRequest request;
    request.set_session(session);
    v1::SessionInfo info;
    return stub_->GetSession(WithDeadline(&c), request, &info);
  }
  grpc::Status Create(const std::string& name, std::string* id = nullptr) {
    grpc::ClientContext c;
    v1::CreateSessionRequest request;
    request.set_name(name);
    request.mutable_sample()->set_points(500);
    v1::SessionInfo info;
    grpc::Status s = stub_->CreateSession(WithDeadline(&c), request, &info);
    if (id != nullptr) *id = info.id();
    return s;
  }
  grpc::Status Delete(const std::string& session) {
    grpc::ClientContext c;
    v1::DeleteSessionRequest request;
    request.set_session(session);
    v1::DeleteSessionResponse response;
    return stub_->DeleteSession(WithDeadline(&c), request, &response);
  }
  grpc::Status Apply(const std::string& session, const std::string& client = "") {
    grpc::ClientContext c;
    v1::ToolRequest request;
    request.set_session(session);
    request.set_tool("radii");
    request.set_client(client);
    v1::ToolResponse response;
    return stub_->Apply(WithDeadline(&c), request, &response);
  }
  grpc::Status Undo(const std::string& session, bool redo = false) {
    grpc::ClientContext c;
    v1::UndoRequest request;
    request.set_session(session);
    v1::ToolResponse response;
    return redo ? stub_->Redo(WithDeadline(&c), request, &response)
                : stub_->Undo(WithDeadline(&c), request, &response);
  }
  grpc::Status Select(const std::string& session, const std::string& client,
                      v1::SelectOp op = v1::SELECT_OP_INVERT, std::uint64_t* selected = nullptr) {
    grpc::ClientContext c;
    v1::SelectRequest request;
    request.set_session(session);
    request.set_client(client);
    request.set_op(op);
    v1::SelectResponse response;
    grpc::Status s = stub_->Select(WithDeadline(&c), request, &response);
    if (selected != nullptr) *selected = response.selected();
    return s;
  }
  // An UpdatePresence as `client`; `leave` passes the rate limit, so calls may follow closely.
  grpc::Status Presence(const std::string& session, const std::string& client, bool leave = true,
                        std::uint32_t* clients = nullptr) {
    grpc::ClientContext c;
    v1::PresenceRequest request;
    request.set_session(session);
    request.set_client(client);
    request.set_label("tab");
    request.set_leave(leave);
    v1::PresenceResponse response;
    grpc::Status s = stub_->UpdatePresence(WithDeadline(&c), request, &response);
    if (clients != nullptr) *clients = response.clients();
    return s;
  }
  // The stream's status after its first message (OK when one arrived).
  grpc::Status Watch(const std::string& session) {
    grpc::ClientContext c;
    v1::WatchRequest request;
    request.set_session(session);
    auto reader = stub_->Watch(WithDeadline(&c), request);
    v1::WatchEvent event;
    if (reader->Read(&event)) {
      c.TryCancel();
      reader->Finish();
      return grpc::Status::OK;
    }
    return reader->Finish();
  }
  grpc::Status Download(const std::string& session) {
    grpc::ClientContext c;
    v1::DownloadRequest request;
    request.set_session(session);
    request.set_format(v1::FILE_FORMAT_XYZ);
    auto reader = stub_->Download(WithDeadline(&c), request);
    v1::DownloadChunk chunk;
    while (reader->Read(&chunk)) {
    }
    return reader->Finish();
  }
  grpc::Status Backup() {
    grpc::ClientContext c;
    auto reader = stub_->Backup(WithDeadline(&c), v1::BackupRequest());
    v1::BackupChunk chunk;
    while (reader->Read(&chunk)) {
    }
    return reader->Finish();
  }
  grpc::Status Upload(const std::string& name) {
    grpc::ClientContext c;
    v1::UploadResponse response;
    auto writer = stub_->Upload(WithDeadline(&c), &response);
    v1::UploadRequest header;
    header.mutable_header()->set_name(name);
    header.mutable_header()->set_file_name("points.xyz");
    writer->Write(header);
    v1::UploadRequest data;
    data.set_data("0 0 0\n1 0 0\n0 1 0\n");
    writer->Write(data);
    writer->WritesDone();
    return writer->Finish();
  }
  grpc::Status Classify(const std::string& session) {
    grpc::ClientContext c;
    v1::ClassifyOutliersRequest request;
    request.set_session(session);
    auto reader = stub_->ClassifyOutliers(WithDeadline(&c), request);
    v1::ClassifyOutliersChunk chunk;
    while (reader->Read(&chunk)) {
    }
    return reader->Finish();
  }
  grpc::Status Tools() {
    grpc::ClientContext c;
    v1::ListToolsResponse response;
    return stub_->ListTools(WithDeadline(&c), {}, &response);
  }
  // One request on an Edit stream: its error (or OK), or the stream's status when it ended
  // without answering.
  grpc::Status Edit(const std::string& session) {
    grpc::ClientContext c;
    auto stream = stub_->Edit(WithDeadline(&c));
    v1::ToolRequest request;
    request.set_session(session);
    request.set_tool("radii");
    request.set_request_id(7);
    stream->Write(request);
    stream->WritesDone();
    v1::ToolResponse response;
    if (stream->Read(&response)) {
      stream->Finish();
      return grpc::Status(static_cast<grpc::StatusCode>(response.error_code()),
                          response.error_message());
    }
    return stream->Finish();
  }

  v1::ScanClean::Stub* stub() { return stub_.get(); }

 private:
  std::unique_ptr<v1::ScanClean::Stub> stub_;
};

// Every RPC's status code for `calls` on `session` (created beforehand by an admin), by name.
std::map<std::string, grpc::StatusCode> EveryCall(Calls& calls, const std::string& session) {
  std::map<std::string, grpc::StatusCode> out;
  out["ListSessions"] = calls.List().error_code();
  out["GetSession"] = calls.Get(session).error_code();
  out["ListTools"] = calls.Tools().error_code();
  out["Watch"] = calls.Watch(session).error_code();
  out["UpdatePresence"] = calls.Presence(session, "").error_code();
  out["Download"] = calls.Download(session).error_code();
  out["ClassifyOutliers"] = calls.Classify(session).error_code();
  out["Apply"] = calls.Apply(session).error_code();
  out["Edit"] = calls.Edit(session).error_code();
  out["Undo"] = calls.Undo(session).error_code();
  out["Redo"] = calls.Undo(session, /*redo=*/true).error_code();
  out["Select"] = calls.Select(session, "").error_code();
  static int counter = 0;
  out["CreateSession"] = calls.Create(absl::StrCat("created-", ++counter)).error_code();
  out["Upload"] = calls.Upload(absl::StrCat("uploaded-", ++counter)).error_code();
  out["Backup"] = calls.Backup().error_code();
  out["DeleteSession"] = calls.Delete(session).error_code();
  return out;
}

const char* const kViewerCalls[] = {"ListSessions", "GetSession",       "ListTools",     "Watch",
                                    "Download",     "ClassifyOutliers", "UpdatePresence"};
const char* const kEditorCalls[] = {"Apply",  "Edit",          "Undo",  "Redo",
                                    "Select", "CreateSession", "Upload"};

std::string MakeSession(const AuthServer& server, const std::string& name) {
  Calls admin(server.Channel(kAdminToken));
  std::string id;
  EXPECT_TRUE(admin.Create(name, &id).ok());
  return id;
}

TEST(AuthServiceTest, EveryCallWithoutAValidTokenIsUnauthenticatedAlike) {
  AuthServer server(Transport::kTls);
  const std::string session = MakeSession(server, "s");
  for (const std::string& token :
       {std::string(), std::string("wrong-token-0123456789"), std::string(kViewerToken) + "x",
        std::string(kViewerToken).substr(0, 20)}) {
    Calls calls(server.Channel(token));
    for (const auto& [rpc, code] : EveryCall(calls, session)) {
      EXPECT_EQ(code, grpc::StatusCode::UNAUTHENTICATED) << rpc << " with '" << token << "'";
    }
  }
  // One message for every refusal: it does not tell a missing token from a wrong one.
  const grpc::Status missing = Calls(server.Channel("")).Get(session);
  const grpc::Status wrong = Calls(server.Channel("wrong-token-0123456789")).Get(session);
  EXPECT_EQ(missing.error_message(), wrong.error_message());
  EXPECT_EQ(missing.error_message().find("token-"), std::string::npos);
  // Nothing was created, deleted or changed.
  EXPECT_EQ(server.manager().List().size(), 1u);
  EXPECT_EQ((*server.manager().Get(session))->version(), 0u);
}

TEST(AuthServiceTest, ViewerReadsButCannotChangeAnything) {
  AuthServer server(Transport::kTls);
  const std::string session = MakeSession(server, "s");
  Calls viewer(server.Channel(kViewerToken));
  const auto codes = EveryCall(viewer, session);
  for (const char* rpc : kViewerCalls) EXPECT_EQ(codes.at(rpc), grpc::StatusCode::OK) << rpc;
  for (const char* rpc : kEditorCalls) {
    EXPECT_EQ(codes.at(rpc), grpc::StatusCode::PERMISSION_DENIED) << rpc;
  }
  EXPECT_EQ(codes.at("DeleteSession"), grpc::StatusCode::PERMISSION_DENIED);
  EXPECT_EQ(codes.at("Backup"), grpc::StatusCode::PERMISSION_DENIED);
  EXPECT_EQ(server.manager().List().size(), 1u);
  EXPECT_EQ((*server.manager().Get(session))->version(), 0u);
}

TEST(AuthServiceTest, EditorEditsButCannotDelete) {
  AuthServer server(Transport::kTls);
  const std::string session = MakeSession(server, "s");
  Calls editor(server.Channel(kEditorToken));
  const auto codes = EveryCall(editor, session);
  for (const char* rpc : kViewerCalls) EXPECT_EQ(codes.at(rpc), grpc::StatusCode::OK) << rpc;
  for (const char* rpc : kEditorCalls) EXPECT_EQ(codes.at(rpc), grpc::StatusCode::OK) << rpc;
  EXPECT_EQ(codes.at("DeleteSession"), grpc::StatusCode::PERMISSION_DENIED);
  EXPECT_EQ(codes.at("Backup"), grpc::StatusCode::PERMISSION_DENIED);
  EXPECT_TRUE(server.manager().Get(session).ok());
}

TEST(AuthServiceTest, AdminMayDoEverything) {
  AuthServer server(Transport::kTls);
  const std::string session = MakeSession(server, "s");
  Calls admin(server.Channel(kAdminToken));
  for (const auto& [rpc, code] : EveryCall(admin, session)) {
    // Backup passes the role check; this server keeps its sessions in memory, with no store
    // to copy.
    EXPECT_EQ(code, rpc == "Backup" ? grpc::StatusCode::FAILED_PRECONDITION : grpc::StatusCode::OK)
        << rpc;
  }
  EXPECT_EQ(server.manager().Get(session).status().code(), absl::StatusCode::kNotFound);
}

TEST(AuthServiceTest, TheTokenIdentityOwnsSelectionsAndClientsAreItsSubClients) {
  AuthServer server(Transport::kTls);
  const std::string session = MakeSession(server, "s");
  Calls alice(server.Channel(kEditorToken));
  Calls mallory(server.Channel(kMalloryToken));
  std::uint64_t selected = 0;
  ASSERT_TRUE(alice.Select(session, "", v1::SELECT_OP_INVERT, &selected).ok());
  ASSERT_EQ(selected, 500u);
  // mallory names alice: that is mallory's own sub-client "mallory/alice"; alice keeps hers.
  ASSERT_TRUE(mallory.Select(session, "alice", v1::SELECT_OP_CLEAR).ok());
  // ... and naming alice's sub-clients is refused.
  EXPECT_EQ(mallory.Select(session, "alice/tab2", v1::SELECT_OP_CLEAR).error_code(),
            grpc::StatusCode::PERMISSION_DENIED);
  EXPECT_EQ(mallory.Apply(session, "alice/tab2").error_code(), grpc::StatusCode::PERMISSION_DENIED);
  // Presence too: mallory cannot show up as alice's window, only as one of its own.
  EXPECT_EQ(mallory.Presence(session, "alice/tab2", /*leave=*/false).error_code(),
            grpc::StatusCode::PERMISSION_DENIED);
  std::uint32_t present = 0;
  ASSERT_TRUE(mallory.Presence(session, "alice", /*leave=*/false, &present).ok());
  EXPECT_EQ(present, 1u);
  // That entry is "mallory/alice": alice's own one is another (it would replace an "alice").
  ASSERT_TRUE(alice.Presence(session, "", /*leave=*/false, &present).ok());
  EXPECT_EQ(present, 2u);
  ASSERT_TRUE(alice.Select(session, "alice/tab2", v1::SELECT_OP_INVERT).ok());
  ASSERT_TRUE(alice.Select(session, "tab3", v1::SELECT_OP_INVERT).ok());
  std::shared_ptr<Session> s = *server.manager().Get(session);
  EXPECT_EQ(s->GetSelection("alice").size(), 500u);
  EXPECT_EQ(s->GetSelection("alice/tab2").size(), 500u);
  EXPECT_EQ(s->GetSelection("alice/tab3").size(), 500u);
  EXPECT_EQ(s->GetSelection("mallory/alice").size(), 0u);
}

TEST(AuthServiceTest, APatternHidesOtherSessionsLikeUnknownOnes) {
  AuthServer server(Transport::kTls);
  const std::string secret = MakeSession(server, "secret");
  const std::string team = MakeSession(server, "team-a");
  Calls pat(server.Channel(kPatToken));
  v1::ListSessionsResponse list;
  ASSERT_TRUE(pat.List(&list).ok());
  ASSERT_EQ(list.sessions_size(), 1);
  EXPECT_EQ(list.sessions(0).name(), "team-a");
  EXPECT_TRUE(pat.Get(team).ok());
  EXPECT_TRUE(pat.Apply("team-a").ok());
  // A session outside the pattern answers exactly as one that does not exist.
  for (const std::string& name : {secret, std::string("secret")}) {
    const grpc::Status hidden = pat.Get(name);
    EXPECT_EQ(hidden.error_code(), grpc::StatusCode::NOT_FOUND);
    const std::string unknown_name = name == secret ? "s-000000000000" : "no-such-session";
    const grpc::Status unknown = pat.Get(unknown_name);
    EXPECT_EQ(unknown.error_code(), grpc::StatusCode::NOT_FOUND);
    std::string expected = unknown.error_message();
    expected.replace(expected.find(unknown_name), unknown_name.size(), name);
    EXPECT_EQ(hidden.error_message(), expected);
    EXPECT_EQ(pat.Watch(name).error_code(), grpc::StatusCode::NOT_FOUND);
    EXPECT_EQ(pat.Download(name).error_code(), grpc::StatusCode::NOT_FOUND);
    EXPECT_EQ(pat.Apply(name).error_code(), grpc::StatusCode::NOT_FOUND);
    EXPECT_EQ(pat.Edit(name).error_code(), grpc::StatusCode::NOT_FOUND);
    EXPECT_EQ(pat.Select(name, "").error_code(), grpc::StatusCode::NOT_FOUND);
    EXPECT_EQ(pat.Classify(name).error_code(), grpc::StatusCode::NOT_FOUND);
  }
  // New sessions must be named inside the pattern (a generated name is not).
  EXPECT_EQ(pat.Create("secret-2").error_code(), grpc::StatusCode::PERMISSION_DENIED);
  EXPECT_EQ(pat.Create("").error_code(), grpc::StatusCode::PERMISSION_DENIED);
  EXPECT_EQ(pat.Upload("secret-3").error_code(), grpc::StatusCode::PERMISSION_DENIED);
  EXPECT_TRUE(pat.Create("team-b").ok());
  EXPECT_TRUE(pat.Upload("team-c").ok());
  EXPECT_EQ((*server.manager().Get(secret))->version(), 0u);
}

TEST(AuthServiceTest, MutualTlsIdentifiesTheClientByItsCertificate) {
  AuthServer server(Transport::kMutualTls);
  Calls admin(server.Channel(kAdminToken, "carol"));
  std::string id;
  ASSERT_TRUE(admin.Create("s", &id).ok());
  // The certificate alone: carol, an editor by the certificate rule.
  Calls carol(server.Channel("", "carol"));
  EXPECT_TRUE(carol.Select(id, "tab", v1::SELECT_OP_INVERT).ok());
  EXPECT_EQ((*server.manager().Get(id))->GetSelection("carol/tab").size(), 500u);
  EXPECT_EQ(carol.Delete(id).error_code(), grpc::StatusCode::PERMISSION_DENIED);
  // A token over the certificate decides the caller: vera, a viewer.
  Calls vera(server.Channel(kViewerToken, "carol"));
  EXPECT_EQ(vera.Apply(id).error_code(), grpc::StatusCode::PERMISSION_DENIED);
  // ... and a wrong token is refused even with a good certificate.
  EXPECT_EQ(Calls(server.Channel("wrong-token-0123456789", "carol")).Get(id).error_code(),
            grpc::StatusCode::UNAUTHENTICATED);
  // No certificate, or one from a CA the server does not trust (claiming carol): no connection.
  EXPECT_EQ(Calls(server.Channel(kAdminToken)).Get(id).error_code(), grpc::StatusCode::UNAVAILABLE);
  EXPECT_EQ(Calls(server.Channel(kAdminToken, "eve")).Get(id).error_code(),
            grpc::StatusCode::UNAVAILABLE);
}

TEST(AuthServiceTest, CertificateWithoutARuleIsUnauthenticated) {
  AuthServer server(Transport::kMutualTls,
                    absl::StrCat(kAdminToken, " admin root\ncert viewer dave\n"));
  Calls carol(server.Channel("", "carol"));
  EXPECT_EQ(carol.List().error_code(), grpc::StatusCode::UNAUTHENTICATED);
}

TEST(AuthServiceTest, ReplacedTokensApplyToNewCallsAndToOpenEditStreams) {
  AuthServer server(Transport::kTls);
  const std::string session = MakeSession(server, "s");
  Calls alice(server.Channel(kEditorToken));
  ASSERT_TRUE(alice.Apply(session).ok());
  // An Edit stream opened with alice's token, one request answered.
  grpc::ClientContext c;
  auto stream = alice.stub()->Edit(WithDeadline(&c));
  v1::ToolRequest request;
  request.set_session(session);
  request.set_tool("radii");
  request.set_request_id(1);
  ASSERT_TRUE(stream->Write(request));
  v1::ToolResponse response;
  ASSERT_TRUE(stream->Read(&response));
  EXPECT_EQ(response.error_code(), 0) << response.error_message();
  // The table is replaced: alice is now a viewer.
  server.authenticator().Replace(Tokens(absl::StrCat(kEditorToken, " viewer alice\n")));
  EXPECT_EQ(alice.Apply(session).error_code(), grpc::StatusCode::PERMISSION_DENIED);
  request.set_request_id(2);
  ASSERT_TRUE(stream->Write(request));
  ASSERT_TRUE(stream->Read(&response));
  EXPECT_EQ(response.request_id(), 2u);
  EXPECT_EQ(response.error_code(), static_cast<int>(grpc::StatusCode::PERMISSION_DENIED));
  // ... and then revoked.
  server.authenticator().Replace(Tokens(absl::StrCat(kAdminToken, " admin root\n")));
  request.set_request_id(3);
  ASSERT_TRUE(stream->Write(request));
  ASSERT_TRUE(stream->Read(&response));
  EXPECT_EQ(response.error_code(), static_cast<int>(grpc::StatusCode::UNAUTHENTICATED));
  stream->WritesDone();
  EXPECT_TRUE(stream->Finish().ok());
  EXPECT_EQ(alice.Get(session).error_code(), grpc::StatusCode::UNAUTHENTICATED);
  EXPECT_EQ((*server.manager().Get(session))->version(), 2u);
}

TEST(AuthServiceTest, PresenceShowsTheIdentitiesOnASession) {
  AuthServer server(Transport::kTls);
  const std::string session = MakeSession(server, "s");
  Calls alice(server.Channel(kEditorToken));
  auto presence = [&] {
    auto stub = v1::ScanClean::NewStub(server.Channel(kViewerToken));
    grpc::ClientContext c;
    v1::GetSessionRequest request;
    request.set_session(session);
    v1::SessionInfo info;
    EXPECT_TRUE(stub->GetSession(WithDeadline(&c), request, &info).ok());
    std::map<std::string, std::pair<int, int>> out;
    for (const v1::Presence& p : info.presence()) {
      out[p.client()] = {static_cast<int>(p.watch_streams()), static_cast<int>(p.edit_streams())};
    }
    return out;
  };
  EXPECT_TRUE(presence().empty());
  // alice watches as her sub-client "tab2" and edits as herself.
  grpc::ClientContext watch_context;
  v1::WatchRequest watch;
  watch.set_session(session);
  watch.set_client("tab2");
  auto reader = alice.stub()->Watch(WithDeadline(&watch_context), watch);
  v1::WatchEvent event;
  ASSERT_TRUE(reader->Read(&event));
  grpc::ClientContext edit_context;
  auto stream = alice.stub()->Edit(WithDeadline(&edit_context));
  v1::ToolRequest request;
  request.set_session(session);
  request.set_tool("radii");
  ASSERT_TRUE(stream->Write(request));
  v1::ToolResponse response;
  ASSERT_TRUE(stream->Read(&response));
  const auto during = presence();
  ASSERT_EQ(during.size(), 2u);
  EXPECT_EQ(during.at("alice/tab2"), std::make_pair(1, 0));
  EXPECT_EQ(during.at("alice"), std::make_pair(0, 1));
  stream->WritesDone();
  EXPECT_TRUE(stream->Finish().ok());
  watch_context.TryCancel();
  reader->Finish();
  // The streams' ends reach the server asynchronously.
  const auto until = std::chrono::steady_clock::now() + std::chrono::seconds(30);
  while (!presence().empty() && std::chrono::steady_clock::now() < until) {
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  EXPECT_TRUE(presence().empty());
}

TEST(AuthServiceTest, TokensWorkOverPlaintextOnLoopback) {
  AuthServer server(Transport::kPlaintext);
  const std::string session = MakeSession(server, "s");
  ASSERT_FALSE(session.empty());
  EXPECT_TRUE(Calls(server.Channel(kViewerToken)).Get(session).ok());
  EXPECT_EQ(Calls(server.Channel(kViewerToken)).Apply(session).error_code(),
            grpc::StatusCode::PERMISSION_DENIED);
  EXPECT_EQ(Calls(server.Channel("")).Get(session).error_code(), grpc::StatusCode::UNAUTHENTICATED);
}

TEST(ConnectTest, RefusesToSendATokenInTheClearBeyondLoopback) {
  client::ConnectOptions o;
  o.token = kViewerToken;
  for (const char* target :
       {"10.1.2.3:50051", "scanclean.example.org:443", "0.0.0.0:1", "127.0.0.1.nip.io:50051"}) {
    EXPECT_EQ(client::Connect(target, o).status().code(), absl::StatusCode::kInvalidArgument)
        << target;
  }
  EXPECT_TRUE(client::Connect("127.0.0.1:50051", o).ok());
  EXPECT_TRUE(client::Connect("localhost:50051", o).ok());
  o.tls_ca_file = "/nonexistent/ca.pem";
  EXPECT_EQ(client::Connect("10.1.2.3:50051", o).status().code(), absl::StatusCode::kNotFound);
  o.tls_ca_file = "";
  o.tls_cert_file = Certs().carol_cert;
  o.tls_key_file = Certs().carol_key;
  EXPECT_EQ(client::Connect("127.0.0.1:50051", o).status().code(),
            absl::StatusCode::kInvalidArgument);  // a certificate needs TLS
}

TEST(TlsTest, CredentialsNeedACertificateAndItsKey) {
  service::ServerTlsFiles files;
  EXPECT_TRUE(service::MakeServerCredentials(files).ok());  // plaintext
  files.cert_file = Certs().server_cert;
  EXPECT_EQ(service::MakeServerCredentials(files).status().code(),
            absl::StatusCode::kInvalidArgument);
  files.key_file = "/nonexistent/server.key";
  EXPECT_EQ(service::MakeServerCredentials(files).status().code(), absl::StatusCode::kNotFound);
  files.key_file = Certs().server_key;
  EXPECT_TRUE(service::MakeServerCredentials(files).ok());
  service::ServerTlsFiles ca_only;
  ca_only.client_ca_file = Certs().ca;
  EXPECT_EQ(service::MakeServerCredentials(ca_only).status().code(),
            absl::StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace scanclean
