// The socket protocol's framing and request validation (daemon/runtime/request_parse.h),
// the code nf::rt::Server runs on every byte a client sends. Seeded, deterministic.
#include <random>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "daemon/runtime/request_parse.h"

namespace nf::rt {
namespace {

using Event = LineSplitter::Event;

struct Got {
  std::vector<std::string> lines;  // "" entries are lines; oversize events are recorded as "<oversize>"
  std::vector<Event> kinds;
};

Got split(const std::vector<std::string>& chunks, size_t max_line) {
  LineSplitter s;
  Got g;
  for (const auto& ch : chunks)
    s.feed(ch, max_line, [&](Event e, std::string_view line) {
      g.kinds.push_back(e);
      g.lines.push_back(e == Event::line ? std::string(line) : "<oversize>");
      return true;
    });
  return g;
}

TEST(LineSplitter, CompleteLinesInOneChunk) {
  const Got g = split({"a\nbc\n\nd"}, 100);
  EXPECT_EQ(g.lines, (std::vector<std::string>{"a", "bc", ""}));
}

TEST(LineSplitter, LineAcrossChunksAndPartialTailKept) {
  LineSplitter s;
  std::vector<std::string> lines;
  auto f = [&](Event e, std::string_view l) {
    EXPECT_EQ(e, Event::line);
    lines.emplace_back(l);
    return true;
  };
  s.feed("{\"id\": 99, \"cm", 100, f);
  EXPECT_TRUE(lines.empty());
  EXPECT_EQ(s.buffered(), 14u);
  s.feed("d\": \"ping\"}\n", 100, f);
  ASSERT_EQ(lines.size(), 1u);
  EXPECT_EQ(lines[0], "{\"id\": 99, \"cmd\": \"ping\"}");
  EXPECT_EQ(s.buffered(), 0u);
}

TEST(LineSplitter, LimitIsInclusiveAndOversizeIsOneEventPerLine) {
  const std::string ok(10, 'x'), big(11, 'y');
  Got g = split({ok + "\n" + big + "\nz\n"}, 10);
  EXPECT_EQ(g.lines, (std::vector<std::string>{ok, "<oversize>", "z"}));
  EXPECT_EQ(g.kinds[1], Event::oversize);
  // The oversize line exceeds the limit before its newline arrives: reported at once,
  // the rest discarded up to the newline, the next line intact.
  g = split({big, "more bytes of the same line", "\nz\n"}, 10);
  EXPECT_EQ(g.lines, (std::vector<std::string>{"<oversize>", "z"}));
  EXPECT_EQ(g.kinds[0], Event::oversize_open);
  EXPECT_EQ(oversize_message(Event::oversize, 10), "request line longer than 10 bytes; discarded");
  EXPECT_EQ(oversize_message(Event::oversize_open, 10),
            "request line longer than 10 bytes; discarded up to its newline");
}

TEST(LineSplitter, StopsWhenTheCallbackSaysSo) {
  LineSplitter s;
  int n = 0;
  EXPECT_FALSE(s.feed("a\nb\nc\n", 10, [&](Event, std::string_view) { return ++n < 2; }));
  EXPECT_EQ(n, 2);
}

// Property: however the bytes are chunked, the same lines and the same number of
// oversize events come out (only the oversize message's wording may differ).
TEST(LineSplitter, ChunkingDoesNotChangeTheLines) {
  std::mt19937 rng(20261213);
  const std::string alphabet = "ab{}\":\n\n\r ";
  for (int trial = 0; trial < 500; ++trial) {
    std::string stream;
    const size_t len = rng() % 400;
    for (size_t i = 0; i < len; ++i) stream.push_back(alphabet[rng() % alphabet.size()]);
    const size_t max_line = 1 + rng() % 40;
    std::vector<std::string> chunks;
    for (size_t at = 0; at < stream.size();) {
      const size_t n = std::min(stream.size() - at, size_t(rng() % 50));
      chunks.push_back(stream.substr(at, n));
      at += n;
    }
    EXPECT_EQ(split(chunks, max_line).lines, split({stream}, max_line).lines) << "trial " << trial;
  }
}

// ---------------------------------------------------------------- parse_request

ParsedRequest parse(const std::string& s) { return parse_request(s); }

TEST(ParseRequest, BlankLinesAreIgnored) {
  for (const char* s : {"", " ", "\t \t", "\r", "  \r"}) EXPECT_EQ(parse(s).kind, ParsedRequest::Kind::blank) << s;
}

TEST(ParseRequest, AWellFormedRequest) {
  ParsedRequest r = parse("{\"id\": 7, \"cmd\": \"status\", \"histograms\": true}\r");
  ASSERT_EQ(r.kind, ParsedRequest::Kind::request);
  EXPECT_EQ(r.id, 7);
  EXPECT_EQ(r.cmd, "status");
  EXPECT_EQ(r.body["histograms"], true);
  r = parse("{\"cmd\": \"ping\"}");
  ASSERT_EQ(r.kind, ParsedRequest::Kind::request);
  EXPECT_TRUE(r.id.is_null());
  r = parse("{\"id\": \"" + std::string(128, 'k') + "\", \"cmd\": \"ping\"}");
  ASSERT_EQ(r.kind, ParsedRequest::Kind::request);
  EXPECT_EQ(r.id, std::string(128, 'k'));
}

// The same cases as test_nailforced.ClientsTest.test_malformed_input_every_kind, at the
// parser: code, and which id is echoed.
TEST(ParseRequest, EveryKindOfMalformedLineHasACode) {
  struct Case {
    std::string line;
    const char* code;
    nlohmann::json id;
  };
  const std::vector<Case> cases = {
      {"this is not json", "malformed", nullptr},
      {"{\"cmd\": \"status\"", "malformed", nullptr},
      {"\xff\xfe{\"cmd\":\"\xc3\x28\"}", "malformed", nullptr},
      {"{\"cmd\": \"\xc3\x28\"}", "malformed", nullptr},
      {"[1, 2, 3]", "invalid_request", nullptr},
      {"\"just a string\"", "invalid_request", nullptr},
      {"42", "invalid_request", nullptr},
      {"{\"id\": 5}", "invalid_request", 5},
      {"{\"id\": \"x\", \"cmd\": null}", "invalid_request", "x"},
      {"{\"id\": {\"x\": 1}, \"cmd\": \"status\"}", "invalid_request", nullptr},
      {"{\"id\": 1.5, \"cmd\": \"status\"}", "invalid_request", nullptr},
      {"{\"id\": \"" + std::string(129, 'k') + "\", \"cmd\": \"ping\"}", "invalid_request", nullptr},
      {"{\"id\": 6, \"cmd\": 42}", "invalid_request", 6},
  };
  for (const Case& c : cases) {
    const ParsedRequest r = parse(c.line);
    ASSERT_EQ(r.kind, ParsedRequest::Kind::error) << c.line;
    EXPECT_EQ(r.code, c.code) << c.line;
    EXPECT_EQ(r.id, c.id) << c.line;
    EXPECT_FALSE(r.message.empty());
  }
}

TEST(ParseRequest, DeepNestingIsAnErrorNotACrash) {
  const std::string deep = std::string(30000, '[') + std::string(30000, ']');
  const ParsedRequest r = parse(deep);
  ASSERT_EQ(r.kind, ParsedRequest::Kind::error);
  EXPECT_EQ(r.code, "invalid_request");
  EXPECT_EQ(parse(std::string(30000, '{')).code, "malformed");
}

TEST(ParseTopics, DefaultBothListedOnesOrAnError) {
  ParsedTopics t = parse_topics(nlohmann::json::parse(R"({"cmd":"subscribe"})"));
  EXPECT_TRUE(t.ok && t.predictions && t.status);
  t = parse_topics(nlohmann::json::parse(R"({"topics":["status"]})"));
  EXPECT_TRUE(t.ok && !t.predictions && t.status);
  t = parse_topics(nlohmann::json::parse(R"({"topics":["gossip"]})"));
  EXPECT_FALSE(t.ok);
  for (const char* bad : {R"({"topics":[]})", R"({"topics":"status"})", R"({"topics":["status", 3]})"})
    EXPECT_FALSE(parse_topics(nlohmann::json::parse(bad)).ok) << bad;
}

TEST(ParseTopics, FramesOnlyWhenNamedAndTheErrorListsEveryTopic) {
  // Issue 15 item 9: the bad-topic error omitted "frames", a valid topic.
  ParsedTopics t = parse_topics(nlohmann::json::parse(R"({"cmd":"subscribe"})"));
  EXPECT_FALSE(t.frames);
  t = parse_topics(nlohmann::json::parse(R"({"topics":["frames"]})"));
  EXPECT_TRUE(t.ok && t.frames && !t.predictions && !t.status);
  t = parse_topics(nlohmann::json::parse(R"({"topics":["frames","status"]})"));
  EXPECT_TRUE(t.ok && t.frames && !t.predictions && t.status);
  t = parse_topics(nlohmann::json::parse(R"({"topics":["gossip"]})"));
  EXPECT_EQ(t.message, "unknown topic \"gossip\" (expected \"predictions\", \"status\" or \"frames\")");
  t = parse_topics(nlohmann::json::parse(R"({"topics":[]})"));
  EXPECT_EQ(t.message, "\"topics\" must be a non-empty array of \"predictions\", \"status\" or \"frames\"");
}

// ---------------------------------------------------------------- record_start name

TEST(SessionFileName, ValidNamesGetTheirExtension) {
  EXPECT_EQ(session_file_name("take1").file, "take1.h5");
  EXPECT_EQ(session_file_name("take1.h5").file, "take1.h5");
  EXPECT_EQ(session_file_name("P05_index-2026.12.13").file, "P05_index-2026.12.13.h5");
  EXPECT_EQ(session_file_name("_x").file, "_x.h5");
  EXPECT_EQ(session_file_name(std::string(252, 'a')).file, std::string(252, 'a') + ".h5");  // 255 with it
  EXPECT_EQ(session_file_name(std::string(252, 'a') + ".h5").file.size(), 255u);
}

TEST(SessionFileName, EachRefusalSaysWhatIsWrong) {
  // Issue 15 item 9: a 255+ character name got the character-set message, and a name
  // starting with '-' ("-rf.h5") was accepted.
  auto msg = [](const nlohmann::json& n) {
    const SessionName r = session_file_name(n);
    EXPECT_FALSE(r.ok) << n.dump();
    return r.message;
  };
  EXPECT_EQ(msg(std::string(300, 'a')), "\"name\" is 300 characters; at most 255 (a file name, \".h5\" included)");
  EXPECT_EQ(msg(std::string(253, 'a')),
            "\"name\" is 253 characters, 256 with the \".h5\" added; at most 255 (a file name, \".h5\" included)");
  EXPECT_EQ(msg(std::string(253, 'a') + ".h5"),
            "\"name\" is 256 characters; at most 255 (a file name, \".h5\" included)");
  EXPECT_EQ(msg("-rf.h5"),
            "\"name\" starts with '-', which commands would take for an option; start with a letter, digit or '_'");
  EXPECT_EQ(msg(".hidden"), "\"name\" starts with '.' (a hidden file); start with a letter, digit or '_'");
  EXPECT_EQ(msg("a/b"), "\"name\" has '/' at position 1; expected a file name of letters, digits, '-', '_' and '.' "
                        "(no '/': the file goes in the session directory)");
  EXPECT_EQ(msg("caf\xc3\xa9"), "\"name\" has byte 0xc3 at position 3; expected a file name of letters, digits, "
                                "'-', '_' and '.'");
  EXPECT_EQ(msg(""), "\"name\" is empty; expected a file name of letters, digits, '-', '_' and '.'");
  EXPECT_EQ(msg(42), "\"name\" must be a string: a file name of letters, digits, '-', '_' and '.'");
}

}  // namespace
}  // namespace nf::rt
