#pragma once
// The socket protocol's request framing and validation (docs/protocol.md, "Framing",
// "Requests and replies"), as pure functions without sockets so that unit tests and the
// fuzz target (tests/fuzz/fuzz_protocol.cpp) exercise exactly what nf::rt::Server runs.
//
//  - LineSplitter: bytes as they arrive (any chunking) -> complete lines, or one
//    "oversize" event per line longer than the limit (discarded up to its newline).
//    The sequence of events does not depend on how the bytes were chunked.
//  - parse_request: one line -> blank (ignored), a request (id, cmd, body), or an error
//    with a protocol code and message. Never throws.
//  - parse_topics: the "topics" parameter of subscribe / unsubscribe.
//  - session_file_name: record_start's "name" -> the file name, or why it is refused.
#include <cstddef>
#include <string>
#include <string_view>
#include <vector>

#include <nlohmann/json.hpp>

namespace nf::rt {

class LineSplitter {
 public:
  enum class Event : unsigned char {
    line,            // `text` is one complete line, without its '\n'
    oversize,        // a line longer than the limit ended (its newline was in this chunk)
    oversize_open,   // a line exceeded the limit before its newline: the rest is discarded
  };
  // Called once per event; return false to stop at once (the client went away; the
  // splitter's state is then unspecified and it must not be fed again).
  template <class F>
  bool feed(std::string_view chunk, size_t max_line_bytes, F&& on_event);

  bool discarding() const { return discarding_; }
  size_t buffered() const { return in_.size(); }

 private:
  std::string in_;
  bool discarding_ = false;  // inside an oversize line: skip to its newline
};

// The error message of an oversize event (the code is always "oversize").
std::string oversize_message(LineSplitter::Event e, size_t max_line_bytes);

struct ParsedRequest {
  enum class Kind : unsigned char { blank, request, error };
  Kind kind = Kind::blank;
  nlohmann::json id;     // the request's id; for an error, the id to echo (null if none / unusable)
  std::string cmd;       // request
  nlohmann::json body;   // request: the whole object
  std::string code;      // error: a protocol error code (docs/protocol.md)
  std::string message;   // error
};

// A trailing '\r' is removed; a line of only spaces and tabs is blank.
ParsedRequest parse_request(std::string_view line);

struct ParsedTopics {
  bool ok = false;
  bool predictions = false, status = false;  // which topics the request names
  bool frames = false;                       // JPEG previews: only when named, never a default
  std::string message;                       // !ok: why (code "invalid_value")
};
// The "topics" member of a subscribe/unsubscribe body (absent: predictions and status).
// An error names every valid topic.
ParsedTopics parse_topics(const nlohmann::json& body);

struct SessionName {
  bool ok = false;
  std::string file;     // ok: the file name, ".h5" appended when missing
  std::string message;  // !ok: why (code "invalid_value")
};
// record_start's "name": letters, digits, '-', '_' and '.', not starting with '-' or '.',
// at most 255 bytes as a file name (NAME_MAX) with its ".h5".
SessionName session_file_name(const nlohmann::json& name);

template <class F>
bool LineSplitter::feed(std::string_view chunk, size_t max_line_bytes, F&& on_event) {
  size_t start = 0;
  for (size_t i = 0; i < chunk.size(); ++i) {
    if (chunk[i] != '\n') continue;
    if (discarding_) {
      discarding_ = false;
    } else if (in_.size() + (i - start) > max_line_bytes) {
      in_.clear();
      if (!on_event(Event::oversize, std::string_view())) return false;
    } else {
      in_.append(chunk.data() + start, i - start);
      std::string line;
      line.swap(in_);
      if (!on_event(Event::line, std::string_view(line))) return false;
    }
    start = i + 1;
  }
  if (!discarding_) {
    in_.append(chunk.data() + start, chunk.size() - start);
    if (in_.size() > max_line_bytes) {
      in_.clear();
      discarding_ = true;
      if (!on_event(Event::oversize_open, std::string_view())) return false;
    }
  }
  return true;
}

}  // namespace nf::rt
