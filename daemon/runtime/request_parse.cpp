#include "daemon/runtime/request_parse.h"

#include <cstdio>

namespace nf::rt {

std::string oversize_message(LineSplitter::Event e, size_t max_line_bytes) {
  return "request line longer than " + std::to_string(max_line_bytes) + " bytes; discarded" +
         (e == LineSplitter::Event::oversize_open ? " up to its newline" : "");
}

namespace {
ParsedRequest error(nlohmann::json id, const char* code, std::string message) {
  ParsedRequest r;
  r.kind = ParsedRequest::Kind::error;
  r.id = std::move(id);
  r.code = code;
  r.message = std::move(message);
  return r;
}
}  // namespace

ParsedRequest parse_request(std::string_view line) {
  if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
  if (line.find_first_not_of(" \t") == std::string_view::npos) return {};  // blank lines are ignored
  nlohmann::json j = nlohmann::json::parse(line, nullptr, /*allow_exceptions=*/false);
  if (j.is_discarded()) return error(nullptr, "malformed", "not a JSON document (or not UTF-8)");
  if (!j.is_object()) return error(nullptr, "invalid_request", "a request is a JSON object");
  nlohmann::json id = nullptr;
  if (const auto it = j.find("id"); it != j.end()) {
    const bool ok = it->is_null() || it->is_number_integer() ||
                    (it->is_string() && it->get_ref<const std::string&>().size() <= 128);
    if (!ok) return error(nullptr, "invalid_request", "\"id\" must be an integer or a string of at most 128 bytes");
    id = *it;
  }
  const auto cmd = j.find("cmd");
  if (cmd == j.end() || !cmd->is_string())
    return error(std::move(id), "invalid_request", "missing \"cmd\" (a string naming the command)");
  ParsedRequest r;
  r.kind = ParsedRequest::Kind::request;
  r.id = std::move(id);
  r.cmd = cmd->get<std::string>();
  r.body = std::move(j);
  return r;
}

namespace {
constexpr const char* kTopics = "\"predictions\", \"status\" or \"frames\"";
}  // namespace

ParsedTopics parse_topics(const nlohmann::json& body) {
  ParsedTopics t;
  const auto it = body.is_object() ? body.find("topics") : body.end();
  if (!body.is_object() || it == body.end()) {
    t.ok = t.predictions = t.status = true;
    return t;
  }
  if (!it->is_array() || it->empty()) {
    t.message = std::string("\"topics\" must be a non-empty array of ") + kTopics;
    return t;
  }
  for (const auto& x : *it) {
    if (!x.is_string() || (x != "predictions" && x != "status" && x != "frames")) {
      t.predictions = t.status = t.frames = false;
      // The value came from the parser, so it is valid UTF-8; replace anyway, never throw.
      t.message = "unknown topic " + x.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace) +
                  " (expected " + kTopics + ")";
      return t;
    }
    (x == "predictions" ? t.predictions : x == "status" ? t.status : t.frames) = true;
  }
  t.ok = true;
  return t;
}

SessionName session_file_name(const nlohmann::json& name) {
  constexpr size_t kMax = 255;  // NAME_MAX: the longest file name Linux file systems take
  constexpr const char* kRule = "a file name of letters, digits, '-', '_' and '.'";
  SessionName r;
  auto refuse = [&](std::string m) {
    r.message = std::move(m);
    return r;
  };
  if (!name.is_string()) return refuse(std::string("\"name\" must be a string: ") + kRule);
  const std::string& n = name.get_ref<const std::string&>();
  if (n.empty()) return refuse(std::string("\"name\" is empty; expected ") + kRule);
  const bool has_ext = n.size() >= 3 && n.compare(n.size() - 3, 3, ".h5") == 0;
  const size_t file_len = n.size() + (has_ext ? 0 : 3);
  if (file_len > kMax) {
    std::string m = "\"name\" is " + std::to_string(n.size()) + " characters";
    if (!has_ext && n.size() <= kMax) m += ", " + std::to_string(file_len) + " with the \".h5\" added";
    return refuse(m + "; at most " + std::to_string(kMax) + " (a file name, \".h5\" included)");
  }
  if (n[0] == '-')
    return refuse("\"name\" starts with '-', which commands would take for an option; start with a letter, "
                  "digit or '_'");
  if (n[0] == '.') return refuse("\"name\" starts with '.' (a hidden file); start with a letter, digit or '_'");
  for (size_t i = 0; i < n.size(); ++i) {
    const unsigned char c = static_cast<unsigned char>(n[i]);
    const bool alnum = (c >= '0' && c <= '9') || (c >= 'A' && c <= 'Z') || (c >= 'a' && c <= 'z');  // ASCII only
    if (alnum || c == '-' || c == '_' || c == '.') continue;
    char shown[16];
    if (c >= 0x20 && c < 0x7f) std::snprintf(shown, sizeof shown, "'%c'", c);
    else std::snprintf(shown, sizeof shown, "byte 0x%02x", c);
    return refuse("\"name\" has " + std::string(shown) + " at position " + std::to_string(i) + "; expected " + kRule +
                  (c == '/' ? " (no '/': the file goes in the session directory)" : ""));
  }
  r.ok = true;
  r.file = has_ext ? n : n + ".h5";
  return r;
}

}  // namespace nf::rt
