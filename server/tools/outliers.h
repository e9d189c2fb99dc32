// Outlier removal (paper §5.3) lives in server/tools/outliers/; this header forwards to its API
// for the tool registry.
#ifndef SCANCLEAN_SERVER_TOOLS_OUTLIERS_H_
#define SCANCLEAN_SERVER_TOOLS_OUTLIERS_H_

#include "server/tools/outliers/outliers.h"  // IWYU pragma: export

#endif  // SCANCLEAN_SERVER_TOOLS_OUTLIERS_H_
