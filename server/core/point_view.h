// PointView: the read-only state a tool sees.
#ifndef SCANCLEAN_SERVER_CORE_POINT_VIEW_H_
#define SCANCLEAN_SERVER_CORE_POINT_VIEW_H_

#include "server/core/hash_grid.h"
#include "server/core/point_set.h"
#include "server/core/selection.h"

namespace scanclean {

// The points of a session, their live hash grid and the calling client's selection. Tools
// read it and return an Edit; the session owns it and is the only one to change it. Valid only
// for the duration of the call that hands it out.
struct PointView {
  const PointSet& points;
  const HashGrid& grid;
  const Selection& selection;
};

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_POINT_VIEW_H_
