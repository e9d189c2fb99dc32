// ClassifyOutliers over a real server on 127.0.0.1: the quantised criteria against a local
// classification, the session's score cache across weight changes, edits and the `outliers`
// tool, chunking, and the error codes.
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "client/lib/session_handle.h"
#include "server/core/brush.h"
#include "server/service/scanclean_service.h"
#include "server/session/outlier_cache.h"
#include "server/session/session_manager.h"
#include "server/tools/outliers/outliers.h"
#include "server/tools/scope.h"

namespace scanclean {
namespace {

using client::OutlierPreview;
using client::Scope;
using client::SessionHandle;

class TestServer {
 public:
  TestServer() {
    auto manager = SessionManager::Open({});
    EXPECT_TRUE(manager.ok()) << manager.status();
    manager_ = std::move(*manager);
    service::ServiceOptions options;
    options.edit_threads = 2;
    options.io_threads = 1;
    service_ = std::make_unique<service::ScanCleanService>(manager_.get(), options);
    grpc::ServerBuilder builder;
    builder.AddListeningPort("127.0.0.1:0", grpc::InsecureServerCredentials(), &port_);
    builder.RegisterService(service_.get());
    server_ = builder.BuildAndStart();
    EXPECT_NE(server_, nullptr);
    channel_ = client::Connect("127.0.0.1:" + std::to_string(port_));
  }
  ~TestServer() {
    service_->BeginShutdown();
    server_->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(5));
    service_->Stop();
  }

  const std::shared_ptr<grpc::Channel>& channel() const { return channel_; }
  service::ScanCleanService& service() { return *service_; }
  std::shared_ptr<Session> Get(const std::string& id) {
    auto session = manager_->Get(id);
    EXPECT_TRUE(session.ok()) << session.status();
    return *session;
  }

 private:
  std::unique_ptr<SessionManager> manager_;
  std::unique_ptr<service::ScanCleanService> service_;
  std::unique_ptr<grpc::Server> server_;
  std::shared_ptr<grpc::Channel> channel_;
  int port_ = 0;
};

class ClassifyServiceTest : public ::testing::Test {
 protected:
  void SetUp() override {
    v1::SampleScan sample;
    sample.set_shape(v1::SampleScan::SHAPE_SPHERE);
    sample.set_points(30000);
    sample.set_noise(0.002);
    sample.set_uniform_outliers(0.02);
    sample.set_seed(5);
    absl::StatusOr<SessionHandle> h = SessionHandle::Create(server_.channel(), "scan", &sample);
    ASSERT_TRUE(h.ok()) << h.status();
    handle_ = std::make_unique<SessionHandle>(*h);
    handle_->set_client("viewer");
    session_ = server_.Get(handle_->id());
    // A brush on the surface at the top of the sphere, and one at its bottom.
    session_->Read("", [&](const SessionView& view) {
      const PointSet& p = view.points;
      const Eigen::AlignedBox3f box = p.LocalBounds();
      const Eigen::Vector3f centre = box.center();
      const float radius = 0.5f * box.sizes().z() / 1.1f;
      auto nearest = [&](const Eigen::Vector3f& target) {
        Slot best = 0;
        for (Slot s = 0; s < p.slot_count(); ++s) {
          if ((p.positions()[s] - target).squaredNorm() <
              (p.positions()[best] - target).squaredNorm()) {
            best = s;
          }
        }
        return p.ToWorld(p.positions()[best]);
      };
      const double size = box.sizes().maxCoeff();
      brush_.center = nearest(centre + Eigen::Vector3f(0.0f, 0.0f, radius));
      brush_.half_extents = Eigen::Vector3d::Constant(0.1 * size);
      far_brush_.center = nearest(centre - Eigen::Vector3f(0.0f, 0.0f, radius));
      far_brush_.half_extents = Eigen::Vector3d::Constant(0.05 * size);
    });
  }

  // The criteria of the session's current state, computed here without the service (and with
  // neighbours searched over the whole set: a view without a grid).
  OutlierScores Local(const Brush& brush, const OutlierOptions& options) {
    ToolScope scope;
    scope.kind = ToolScope::Kind::kBrush;
    scope.brush = brush;
    OutlierScores out;
    session_->Read("viewer", [&](const SessionView& view) {
      const HashGrid no_grid;
      const PointView whole{view.points, no_grid, view.selection};
      absl::StatusOr<OutlierScores> s = ClassifyOutliers(whole, ResolveScope(view, scope), options);
      ASSERT_TRUE(s.ok()) << s.status();
      out = *std::move(s);
    });
    return out;
  }

  TestServer server_;
  std::unique_ptr<SessionHandle> handle_;
  std::shared_ptr<Session> session_;
  Brush brush_;
  Brush far_brush_;
};

TEST_F(ClassifyServiceTest, CriteriaAreTheQuantisedLocalClassification) {
  absl::StatusOr<OutlierPreview> p =
      handle_->ClassifyOutliers({{"k", "12"}}, Scope::InBrush(brush_), /*with_combined=*/true);
  ASSERT_TRUE(p.ok()) << p.status();
  EXPECT_FALSE(p->cached);
  EXPECT_EQ(p->version, 0u);
  OutlierOptions options;
  options.k = 12;
  const OutlierScores local = Local(brush_, options);
  ASSERT_GT(local.size(), 200u);
  ASSERT_EQ(p->ids, local.ids);
  EXPECT_EQ(p->plane, QuantizeScores(local.plane));
  EXPECT_EQ(p->miniball, QuantizeScores(local.miniball));
  EXPECT_EQ(p->reciprocity, QuantizeScores(local.reciprocity));
  EXPECT_EQ(p->statistical, QuantizeScores(local.statistical));
  const std::vector<float> combined = CombineScores(local, options.combination);
  EXPECT_EQ(p->combined, QuantizeScores(combined));
  EXPECT_EQ(p->would_remove, SelectOutliers(local, combined, options).size());
  EXPECT_GE(p->milliseconds, 0.0);
}

TEST_F(ClassifyServiceTest, PreviewAndToolReportWhatTheDefaultsChose) {
  // The preview's first message and the tool's response carry the scales and the cut chosen
  // from the data, the same as the embedded classification's OutlierStats.
  absl::StatusOr<OutlierPreview> p = handle_->ClassifyOutliers({}, Scope::InBrush(brush_));
  ASSERT_TRUE(p.ok()) << p.status();
  const OutlierScores local = Local(brush_, OutlierOptions{});
  const std::map<std::string, double> expected = OutlierStats(local, OutlierOptions{});
  for (const char* key : {"k", "k_auto", "roughness", "skip", "skip_auto", "cut", "cut_auto"}) {
    ASSERT_TRUE(p->stats.contains(key)) << key;
    EXPECT_EQ(p->stats.at(key), expected.at(key)) << key;
  }
  EXPECT_EQ(p->stats.at("k_auto"), 1.0);
  EXPECT_EQ(p->stats.at("skip_auto"), 1.0);
  absl::StatusOr<client::ToolResult> removed =
      handle_->Apply("outliers", {{"skip", "4"}}, Scope::InBrush(brush_));
  ASSERT_TRUE(removed.ok()) << removed.status();
  EXPECT_EQ(removed->stats.at("skip"), 4.0);
  EXPECT_EQ(removed->stats.at("skip_auto"), 0.0);
  EXPECT_EQ(removed->stats.at("k"), expected.at("k"));
  EXPECT_EQ(removed->stats.at("cut"), OutlierOptions::kDefaultThreshold);
}

TEST_F(ClassifyServiceTest, NewWeightsHitTheCacheAndTheToolReusesIt) {
  ASSERT_TRUE(handle_->ClassifyOutliers({}, Scope::InBrush(brush_)).ok());
  const service::ServiceStats before = server_.service().stats();
  EXPECT_EQ(before.outlier_classifications, 1u);

  const SessionHandle::Params moved = {
      {"w_miniball", "1"}, {"w_reciprocity", "0.5"}, {"mode", "linear"}, {"percent", "4"}};
  absl::StatusOr<OutlierPreview> again = handle_->ClassifyOutliers(moved, Scope::InBrush(brush_));
  ASSERT_TRUE(again.ok()) << again.status();
  EXPECT_TRUE(again->cached);
  EXPECT_EQ(again->would_remove, static_cast<std::uint64_t>(std::round(0.04 * again->ids.size())));
  EXPECT_EQ(server_.service().stats().outlier_scores_reused, 1u);
  EXPECT_EQ(session_->outlier_cache().stats().misses, 1u);

  // Applying the removal with the same client, scope, k and skip: no neighbour search.
  v1::ToolRequest request;
  client::FillToolRequest(handle_->id(), 7, "outliers", moved, Scope::InBrush(brush_), "viewer",
                          &request);
  v1::ToolResponse response;
  grpc::ClientContext context;
  const std::unique_ptr<v1::ScanClean::Stub> stub = v1::ScanClean::NewStub(server_.channel());
  ASSERT_TRUE(stub->Apply(&context, request, &response).ok());
  EXPECT_TRUE(response.cached());
  EXPECT_EQ(response.removed(), again->would_remove);
  EXPECT_EQ(response.version(), 1u);
  EXPECT_EQ(server_.service().stats().outlier_classifications, 1u);
  EXPECT_EQ(server_.service().stats().outlier_scores_reused, 2u);
  EXPECT_EQ(session_->outlier_cache().stats().misses, 1u);

  // That removal was inside the scope: the next preview classifies afresh.
  absl::StatusOr<OutlierPreview> after = handle_->ClassifyOutliers({}, Scope::InBrush(brush_));
  ASSERT_TRUE(after.ok());
  EXPECT_FALSE(after->cached);
  EXPECT_EQ(after->version, 1u);
  EXPECT_EQ(after->ids.size(), again->ids.size() - response.removed());

  // A tool run without a cached entry classifies (and says so).
  request.set_request_id(8);
  (*request.mutable_params())["k"] = "10";
  grpc::ClientContext context2;
  ASSERT_TRUE(stub->Apply(&context2, request, &response).ok());
  EXPECT_FALSE(response.cached());
}

TEST_F(ClassifyServiceTest, EditsFarAwayKeepTheCacheEditsInsideDropIt) {
  ASSERT_TRUE(handle_->ClassifyOutliers({}, Scope::InBrush(brush_)).ok());
  absl::StatusOr<client::ToolResult> far = handle_->Apply("erase", {}, Scope::InBrush(far_brush_));
  ASSERT_TRUE(far.ok()) << far.status();
  ASSERT_GT(far->removed, 0u);
  absl::StatusOr<OutlierPreview> kept = handle_->ClassifyOutliers({}, Scope::InBrush(brush_));
  ASSERT_TRUE(kept.ok());
  EXPECT_TRUE(kept->cached);
  EXPECT_EQ(kept->version, 1u);
  EXPECT_EQ(kept->plane, QuantizeScores(Local(brush_, OutlierOptions{}).plane));

  // The undo of the far erase is an edit far away too.
  ASSERT_TRUE(handle_->Undo().ok());
  EXPECT_TRUE(handle_->ClassifyOutliers({}, Scope::InBrush(brush_))->cached);

  Brush inside = brush_;
  inside.half_extents *= 0.2;
  absl::StatusOr<client::ToolResult> erased = handle_->Apply("erase", {}, Scope::InBrush(inside));
  ASSERT_TRUE(erased.ok());
  ASSERT_GT(erased->removed, 0u);
  absl::StatusOr<OutlierPreview> fresh = handle_->ClassifyOutliers({}, Scope::InBrush(brush_));
  ASSERT_TRUE(fresh.ok());
  EXPECT_FALSE(fresh->cached);
  EXPECT_EQ(fresh->version, 3u);
  const OutlierScores local = Local(brush_, OutlierOptions{});
  EXPECT_EQ(fresh->ids, local.ids);
  EXPECT_EQ(fresh->statistical, QuantizeScores(local.statistical));
}

TEST_F(ClassifyServiceTest, SmallChunksReassembleToTheSameAnswer) {
  absl::StatusOr<OutlierPreview> whole =
      handle_->ClassifyOutliers({}, Scope::All(), /*with_combined=*/true);
  ASSERT_TRUE(whole.ok());
  v1::ClassifyOutliersRequest request;
  request.set_session(handle_->id());
  request.set_client("viewer");
  request.mutable_scope()->set_all(true);
  request.set_with_combined(true);
  request.set_chunk_points(1000);
  const std::unique_ptr<v1::ScanClean::Stub> stub = v1::ScanClean::NewStub(server_.channel());
  grpc::ClientContext context;
  auto reader = stub->ClassifyOutliers(&context, request);
  v1::ClassifyOutliersChunk chunk;
  OutlierPreview pieces;
  int messages = 0;
  while (reader->Read(&chunk)) {
    if (messages > 0) {
      EXPECT_EQ(chunk.count(), 0u) << "header fields only in the first message";
    }
    ASSERT_LE(chunk.points(), 1000u);
    ASSERT_TRUE(client::AppendOutlierChunk(chunk, messages == 0, &pieces).ok());
    ++messages;
  }
  ASSERT_TRUE(reader->Finish().ok());
  EXPECT_EQ(messages, static_cast<int>((whole->ids.size() + 999) / 1000));
  EXPECT_TRUE(pieces.cached);
  EXPECT_EQ(pieces.ids, whole->ids);
  EXPECT_EQ(pieces.plane, whole->plane);
  EXPECT_EQ(pieces.combined, whole->combined);
  EXPECT_EQ(pieces.would_remove, whole->would_remove);
}

TEST_F(ClassifyServiceTest, EmptyScopeIsOneEmptyAnswer) {
  Brush nowhere = brush_;
  nowhere.center += Eigen::Vector3d(1000.0, 0.0, 0.0);
  absl::StatusOr<OutlierPreview> p = handle_->ClassifyOutliers({}, Scope::InBrush(nowhere));
  ASSERT_TRUE(p.ok()) << p.status();
  EXPECT_TRUE(p->ids.empty());
  EXPECT_EQ(p->would_remove, 0u);
}

TEST_F(ClassifyServiceTest, ErrorCodes) {
  auto code = [&](const SessionHandle::Params& params, const Scope& scope = Scope::All()) {
    return handle_->ClassifyOutliers(params, scope).status();
  };
  for (const SessionHandle::Params& bad : std::vector<SessionHandle::Params>{
           {{"k", "2"}},
           {{"skip", "-1"}},
           {{"w_plane", "-1"}},
           {{"w_plane", "0"}, {"w_miniball", "0"}, {"w_reciprocity", "0"}, {"w_statistical", "0"}},
           {{"mode", "median"}},
           {{"threshold", "0.5"}, {"percent", "3"}},
           {{"percent", "101"}},
           {{"radius", "1"}}}) {
    const absl::Status s = code(bad);
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << s;
    EXPECT_NE(s.message().find(bad.begin()->first), std::string::npos) << s;
  }
  // The scope given twice.
  EXPECT_EQ(code({{"scope", "all"}}, Scope::All()).code(), absl::StatusCode::kInvalidArgument);
  Brush flat = brush_;
  flat.half_extents.x() = 0.0;
  EXPECT_EQ(code({}, Scope::InBrush(flat)).code(), absl::StatusCode::kInvalidArgument);

  absl::StatusOr<SessionHandle> other = SessionHandle::Open(server_.channel(), handle_->id());
  ASSERT_TRUE(other.ok());
  ASSERT_TRUE(other->Delete().ok());
  const absl::Status gone = code({});
  EXPECT_EQ(gone.code(), absl::StatusCode::kNotFound) << gone;

  v1::ClassifyOutliersRequest request;  // no session
  const std::unique_ptr<v1::ScanClean::Stub> stub = v1::ScanClean::NewStub(server_.channel());
  grpc::ClientContext context;
  auto reader = stub->ClassifyOutliers(&context, request);
  v1::ClassifyOutliersChunk chunk;
  EXPECT_FALSE(reader->Read(&chunk));
  EXPECT_EQ(reader->Finish().error_code(), grpc::StatusCode::INVALID_ARGUMENT);
}

}  // namespace
}  // namespace scanclean
