#pragma once
// The one exception type nailforce throws from start-up, configuration, file parsing
// and offline tools. main() turns it into a message and an exit code. Real-time
// paths never throw; they return status values.
#include <stdexcept>
#include <string>

namespace nf {

class Error : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

}  // namespace nf
