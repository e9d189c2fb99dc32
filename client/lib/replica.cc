#include "client/lib/replica.h"

#include <utility>

#include "absl/strings/str_cat.h"
#include "proto/wire/wire_codec.h"
#include "scanclean/v1/scanclean.pb.h"
#include "server/core/edit.h"

namespace scanclean::client {

absl::Status Replica::Apply(const v1::WatchEvent& event) {
  switch (event.event_case()) {
    case v1::WatchEvent::kSnapshotBegin: {
      absl::StatusOr<PointSet> set =
          wire::SetFromSchema(event.snapshot_begin().schema(), "snapshot_begin.schema");
      if (!set.ok()) {
        ready_ = false;
        return set.status();
      }
      incoming_ = std::move(*set);
      incoming_->Reserve(event.snapshot_begin().point_count());
      incoming_version_ = event.snapshot_begin().version();
      incoming_expected_ = event.snapshot_begin().point_count();
      return absl::OkStatus();
    }
    case v1::WatchEvent::kSnapshotPoints: {
      if (!incoming_.has_value()) {
        ready_ = false;
        return absl::FailedPreconditionError("snapshot points outside a snapshot");
      }
      absl::StatusOr<PointBatch> batch =
          wire::UnpackChunk(event.snapshot_points(), wire::LayoutOf(*incoming_), "snapshot_points");
      if (!batch.ok()) {
        ready_ = false;
        return batch.status();
      }
      Delta add;
      add.added = std::move(*batch);
      if (absl::Status s = ApplyDelta(add, &*incoming_); !s.ok()) {
        ready_ = false;
        return s;
      }
      return absl::OkStatus();
    }
    case v1::WatchEvent::kSnapshotEnd: {
      if (!incoming_.has_value() || event.snapshot_end().version() != incoming_version_) {
        ready_ = false;
        return absl::FailedPreconditionError("snapshot end without a matching begin");
      }
      if (incoming_->size() != incoming_expected_) {
        ready_ = false;
        return absl::DataLossError(absl::StrCat("snapshot announced ", incoming_expected_,
                                                " points, received ", incoming_->size()));
      }
      points_ = std::move(*incoming_);
      incoming_.reset();
      version_ = incoming_version_;
      ready_ = true;
      ++snapshots_;
      return absl::OkStatus();
    }
    case v1::WatchEvent::kDelta: {
      if (!ready_) {
        return absl::FailedPreconditionError(
            absl::StrCat("delta ", event.delta().version(), " before a snapshot"));
      }
      if (event.delta().version() != version_ + 1) {
        ready_ = false;
        return absl::DataLossError(
            absl::StrCat("delta ", event.delta().version(), " does not follow version ", version_));
      }
      absl::StatusOr<Delta> delta = wire::UnpackDelta(event.delta(), points_);
      if (!delta.ok()) {
        ready_ = false;
        return delta.status();
      }
      if (absl::Status s = ApplyDelta(*delta, &points_); !s.ok()) {
        ready_ = false;
        return s;
      }
      version_ = delta->version;
      ++deltas_;
      return absl::OkStatus();
    }
    case v1::WatchEvent::kResync:
      ++resyncs_;
      incoming_.reset();
      ready_ = false;
      return absl::OkStatus();
    case v1::WatchEvent::kProgress:
    case v1::WatchEvent::kPresence:
    case v1::WatchEvent::EVENT_NOT_SET:
      return absl::OkStatus();
  }
  return absl::OkStatus();
}

}  // namespace scanclean::client
