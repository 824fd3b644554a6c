#include "daemon/runtime/request_parse.h"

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

ParsedTopics parse_topics(const nlohmann::json& body) {
  ParsedTopics t;
  const auto it = body.is_object() ? body.find("topics") : body.end();
  if (!body.is_object() || it == body.end()) {
    t.ok = t.predictions = t.status = true;
    return t;
  }
  if (!it->is_array() || it->empty()) {
    t.message = "\"topics\" must be a non-empty array of \"predictions\", \"status\"";
    return t;
  }
  for (const auto& x : *it) {
    if (!x.is_string() || (x != "predictions" && x != "status")) {
      t.predictions = t.status = false;
      // The value came from the parser, so it is valid UTF-8; replace anyway, never throw.
      t.message = "unknown topic " + x.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace) +
                  " (expected \"predictions\" or \"status\")";
      return t;
    }
    (x == "predictions" ? t.predictions : t.status) = true;
  }
  t.ok = true;
  return t;
}

}  // namespace nf::rt
