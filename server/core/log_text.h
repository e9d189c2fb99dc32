// Text from clients (session names, client names, file names) as it may appear in a log line.
#ifndef SCANCLEAN_SERVER_CORE_LOG_TEXT_H_
#define SCANCLEAN_SERVER_CORE_LOG_TEXT_H_

#include <cstddef>
#include <string>
#include <string_view>

namespace scanclean {

// True when `text` holds an ASCII control character (U+0000..U+001F or U+007F).
bool HasControlCharacters(std::string_view text);

// `text` with every control character and backslash escaped (\n, \r, \t, \\, else \xHH), cut
// to `max_bytes` of input with "..." appended, so that one value stays on one log line and
// cannot imitate another line or a field separator. Printable bytes (UTF-8 included) are kept.
std::string LogSafe(std::string_view text, std::size_t max_bytes = 256);

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_LOG_TEXT_H_
