// The daemon's socket protocol (daemon/runtime/request_parse.h: what nf::rt::Server runs
// on every byte a client sends). Input: byte 0 picks the line limit, byte 1 seeds the
// chunking, the rest is the client's byte stream. Properties beyond "no crash":
//  - the stream fed whole and fed in arbitrary chunks yields the same lines and the same
//    number of oversize events;
//  - every line is blank, a request (an object whose "cmd" is the string returned), or an
//    error with one of the parser's codes, a message, and an id that is null, an integer
//    or a string of at most 128 bytes; the error reply serialises;
//  - nothing throws (an exception escaping is a crash for libFuzzer).
#include <cstdio>
#include <cstdlib>
#include <string>
#include <string_view>
#include <vector>

#include "daemon/runtime/request_parse.h"
#include "tests/fuzz/fuzz_target.h"

namespace {

void check(bool ok, const char* what) {
  if (!ok) {
    std::fprintf(stderr, "fuzz_protocol: property violated: %s\n", what);
    std::abort();
  }
}

using nf::rt::LineSplitter;

std::vector<std::string> split(std::string_view stream, size_t max_line, unsigned seed, bool chunked) {
  LineSplitter s;
  std::vector<std::string> out;
  auto on = [&](LineSplitter::Event e, std::string_view line) {
    out.push_back(e == LineSplitter::Event::line ? "L" + std::string(line) : std::string("O"));
    return true;
  };
  if (!chunked) {
    s.feed(stream, max_line, on);
    return out;
  }
  unsigned x = seed * 2654435761u + 1;
  for (size_t at = 0; at < stream.size();) {
    x = x * 1103515245u + 12345u;
    const size_t n = std::min(stream.size() - at, size_t((x >> 16) % 64));  // 0-byte chunks too
    s.feed(stream.substr(at, n), max_line, on);
    at += n;
  }
  return out;
}

void check_line(std::string_view line) {
  const nf::rt::ParsedRequest r = nf::rt::parse_request(line);
  using K = nf::rt::ParsedRequest::Kind;
  if (r.kind == K::blank) return;
  const bool id_ok = r.id.is_null() || r.id.is_number_integer() ||
                     (r.id.is_string() && r.id.get_ref<const std::string&>().size() <= 128);
  check(id_ok, "id is null, an integer or a short string");
  if (r.kind == K::error) {
    check(r.code == "malformed" || r.code == "invalid_request", "error code is malformed / invalid_request");
    check(!r.message.empty(), "error has a message");
    const nlohmann::json reply = {{"type", "error"}, {"id", r.id}, {"code", r.code}, {"message", r.message}};
    (void)reply.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
    return;
  }
  check(r.kind == K::request, "kind is blank, request or error");
  check(r.body.is_object(), "request body is an object");
  check(r.body.contains("cmd") && r.body["cmd"].is_string() && r.body["cmd"] == r.cmd, "cmd is body.cmd");
  // Replies echo the id and cmd, and the server serialises them strictly elsewhere.
  (void)r.body.dump();
  if (r.cmd == "subscribe" || r.cmd == "unsubscribe") {
    const nf::rt::ParsedTopics t = nf::rt::parse_topics(r.body);
    check(t.ok ? (t.predictions || t.status || t.frames) : !t.message.empty(), "topics: some topic, or a message");
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 2) return 0;
  const size_t max_line = data[0] == 255 ? 65536 : 1 + size_t(data[0]) * 4;
  const unsigned seed = data[1];
  const std::string_view stream(reinterpret_cast<const char*>(data + 2), size - 2);
  const std::vector<std::string> whole = split(stream, max_line, seed, false);
  check(whole == split(stream, max_line, seed, true), "chunking changes the lines");
  for (const std::string& e : whole)
    if (e[0] == 'L') check_line(std::string_view(e).substr(1));
  return 0;
}
