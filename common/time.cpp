#include "common/time.h"

#include <ctime>

namespace nf {

std::string utc_timestamp() {
  std::time_t t = std::time(nullptr);
  std::tm tm{};
  gmtime_r(&t, &tm);
  char buf[32];
  std::strftime(buf, sizeof buf, "%Y-%m-%dT%H:%M:%SZ", &tm);
  return buf;
}

std::string compact_utc_timestamp() {
  std::string o;
  for (char ch : utc_timestamp())
    if (ch != ':' && ch != '-') o.push_back(ch);
  return o;
}

}  // namespace nf
