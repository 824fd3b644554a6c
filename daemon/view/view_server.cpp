// Over 500 lines for now: the HTTP routes, the SSE fan-out and the data-socket reader share
// one hub; the route table is the candidate to split out (issue 20 reworks the page).
#include "daemon/view/view_server.h"

#include <arpa/inet.h>
#include <poll.h>
#include <pthread.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <chrono>
#include <condition_variable>
#include <cstdlib>
#include <cstring>
#include <deque>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <ostream>
#include <sstream>
#include <thread>

#include <httplib.h>
#include <nlohmann/json.hpp>

#include "daemon/client/connection.h"

namespace nf::view {

extern const char* const kPageHtml;  // page.html, embedded at build time (view_page.cpp)

namespace fs = std::filesystem;
using json = nlohmann::json;
using Clock = std::chrono::steady_clock;

// ---------------------------------------------------------------------------------------
// Listen address

bool parse_listen(const std::string& s, std::string& host, int& port, std::string& why) {
  std::string h = s, p;
  if (!s.empty() && s[0] == '[') {
    const auto close = s.find(']');
    if (close == std::string::npos) return why = "unterminated '[' in " + s, false;
    h = s.substr(1, close - 1);
    if (close + 1 < s.size()) {
      if (s[close + 1] != ':') return why = "expected ':' after ']' in " + s, false;
      p = s.substr(close + 2);
    }
  } else if (const auto colon = s.rfind(':'); colon != std::string::npos && s.find(':') == colon) {
    h = s.substr(0, colon);
    p = s.substr(colon + 1);
  } else if (!s.empty() && s.find_first_not_of("0123456789") == std::string::npos) {
    h = "127.0.0.1";
    p = s;
  }
  if (h.empty()) return why = "no host in " + s, false;
  if (!p.empty()) {
    if (p.size() > 5 || p.find_first_not_of("0123456789") != std::string::npos)
      return why = "port must be 0..65535 in " + s, false;
    const int v = std::stoi(p);
    if (v > 65535) return why = "port must be 0..65535 in " + s, false;
    port = v;
  }
  host = h;
  return true;
}

bool is_loopback(const std::string& host) {
  if (host == "localhost" || host == "::1") return true;
  in_addr a{};
  if (inet_pton(AF_INET, host.c_str(), &a) == 1) return (ntohl(a.s_addr) >> 24) == 127;
  return false;
}

namespace {

// ---------------------------------------------------------------------------------------
// base64 (the daemon's frames are RFC 4648 with padding)

std::string base64_decode(const std::string& in) {
  auto val = [](unsigned char c) -> int {
    if (c >= 'A' && c <= 'Z') return c - 'A';
    if (c >= 'a' && c <= 'z') return c - 'a' + 26;
    if (c >= '0' && c <= '9') return c - '0' + 52;
    if (c == '+') return 62;
    if (c == '/') return 63;
    return -1;
  };
  std::string out;
  out.reserve(in.size() / 4 * 3);
  uint32_t acc = 0;
  int bits = 0;
  for (unsigned char c : in) {
    if (c == '=') break;
    const int v = val(c);
    if (v < 0) return {};
    acc = acc << 6 | uint32_t(v);
    bits += 6;
    if (bits >= 8) {
      bits -= 8;
      out.push_back(char((acc >> bits) & 0xff));
    }
  }
  return out;
}

// ---------------------------------------------------------------------------------------
// What the daemon last said, shared by the reader thread and the HTTP workers.

struct Hub {
  struct Item {
    uint64_t gen = 0;
    std::string json;
  };
  std::mutex m;
  std::condition_variable cv;
  uint64_t gen = 0;
  bool stopping = false;
  Item status, calib, frame, link;
  std::string jpeg;            // the latest preview
  uint64_t jpeg_seq = 0;
  std::deque<Item> predictions;  // the last 20 s at 30 fps
  std::deque<Item> events;
  std::string session_dir;     // from status.session_dir
  uint64_t n_predictions = 0, n_frames = 0;

  void set(Item& it, std::string j) {
    it.json = std::move(j);
    it.gen = ++gen;
  }
  void push(std::deque<Item>& q, std::string j, size_t cap) {
    q.push_back({++gen, std::move(j)});
    while (q.size() > cap) q.pop_front();
  }
};

void set_link(Hub& hub, bool connected, const std::string& message, const json& hello = nullptr) {
  json j = {{"connected", connected}, {"message", message}};
  if (!hello.is_null()) {
    j["daemon_version"] = hello.value("version", "");
    j["model"] = hello.value("model", json(nullptr));
  }
  {
    std::lock_guard lk(hub.m);
    hub.set(hub.link, j.dump());
  }
  hub.cv.notify_all();
}

void handle_daemon_line(Hub& hub, const std::string& line) {
  json j = json::parse(line, nullptr, false);
  if (j.is_discarded() || !j.is_object()) return;
  const std::string type = j.value("type", "");
  auto dump = [](const json& v) { return v.dump(-1, ' ', false, json::error_handler_t::replace); };
  std::unique_lock lk(hub.m);
  if (type == "prediction") {
    hub.push(hub.predictions, line, 600);
    ++hub.n_predictions;
  } else if (type == "frame") {
    std::string jpeg = base64_decode(j.value("jpeg_b64", ""));
    if (jpeg.size() < 4) return;
    j.erase("jpeg_b64");
    j["bytes"] = jpeg.size();
    hub.jpeg = std::move(jpeg);
    hub.jpeg_seq = j.value("seq", uint64_t(0));
    ++hub.n_frames;
    hub.set(hub.frame, dump(j));
  } else if (type == "status" || (type == "reply" && j.value("cmd", "") == "status" && j.contains("status"))) {
    const json& st = type == "status" ? j : j["status"];
    if (st.contains("session_dir") && st["session_dir"].is_string()) hub.session_dir = st["session_dir"];
    hub.set(hub.status, dump(st));
    if (st.contains("calibration") && st["calibration"].is_object()) hub.set(hub.calib, dump(st["calibration"]));
  } else if (type == "calibration") {
    hub.set(hub.calib, line);
  } else if (type == "reply" && j.value("cmd", "") == "calibrate_status" && j.contains("calibration")) {
    hub.set(hub.calib, dump(j["calibration"]));
  } else if (type == "event") {
    hub.push(hub.events, line, 32);
  } else {
    return;
  }
  lk.unlock();
  hub.cv.notify_all();
}

// The client's connect, with its refusal as text (the page shows it) instead of a throw.
int connect_unix(const std::string& path, std::string& why) {
  try {
    return client::connect_unix(path);
  } catch (const client::Failure& f) {
    why = f.message;
    return -1;
  }
}

// The data-socket reader: (re)connects every second, subscribes to everything, feeds the hub.
void reader(Hub& hub, const std::string& path, const std::atomic<bool>& stop) {
  pthread_setname_np(pthread_self(), "view-reader");
  std::string last_why;
  while (!stop) {
    std::string why;
    const int fd = connect_unix(path, why);
    if (fd < 0) {
      if (why != last_why) set_link(hub, false, why);
      last_why = why;
      for (int i = 0; i < 10 && !stop; ++i) std::this_thread::sleep_for(std::chrono::milliseconds(100));
      continue;
    }
    last_why.clear();
    const std::string req =
        "{\"id\":1,\"cmd\":\"subscribe\",\"topics\":[\"predictions\",\"status\",\"frames\"]}\n"
        "{\"id\":2,\"cmd\":\"status\"}\n{\"id\":3,\"cmd\":\"calibrate_status\"}\n";
    bool ok = ::send(fd, req.data(), req.size(), MSG_NOSIGNAL) == ssize_t(req.size());
    std::string buf;
    bool hello = false;
    char b[65536];
    while (ok && !stop) {
      pollfd p{fd, POLLIN, 0};
      const int r = poll(&p, 1, 200);
      if (r < 0 && errno == EINTR) continue;
      if (r <= 0) continue;
      const ssize_t n = recv(fd, b, sizeof b, 0);
      if (n <= 0) break;
      buf.append(b, size_t(n));
      size_t start = 0;
      for (size_t nl; (nl = buf.find('\n', start)) != std::string::npos; start = nl + 1) {
        std::string line = buf.substr(start, nl - start);
        if (!hello) {
          const json h = json::parse(line, nullptr, false);
          if (h.is_object() && h.value("type", "") == "hello") {
            hello = true;
            set_link(hub, true, "connected to " + path, h);
            continue;
          }
        }
        handle_daemon_line(hub, line);
      }
      buf.erase(0, start);
      if (buf.size() > (8u << 20)) break;  // no newline in 8 MiB: not our daemon
    }
    ::close(fd);
    if (!stop) set_link(hub, false, "connection to nailforced lost; reconnecting");
  }
}

// ---------------------------------------------------------------------------------------
// Reports: files under the sessions directory, read-only.

const char* mime_for(const fs::path& p) {
  const std::string e = p.extension().string();
  if (e == ".html" || e == ".htm") return "text/html; charset=utf-8";
  if (e == ".png") return "image/png";
  if (e == ".jpg" || e == ".jpeg") return "image/jpeg";
  if (e == ".svg") return "image/svg+xml";
  if (e == ".json") return "application/json";
  if (e == ".css") return "text/css";
  if (e == ".csv") return "text/csv; charset=utf-8";
  if (e == ".md" || e == ".txt" || e == ".log") return "text/plain; charset=utf-8";
  return "application/octet-stream";
}

// The file `rel` names under `root`, or "" with an HTTP status and reason. Refuses "..",
// absolute paths, NUL, and anything whose resolved path (symlinks followed) leaves root.
fs::path resolve_under(const fs::path& root, const std::string& rel, int& status, std::string& why) {
  status = 403;
  if (rel.find('\0') != std::string::npos || (!rel.empty() && rel[0] == '/')) return why = "refused path", fs::path();
  std::stringstream ss(rel);
  for (std::string seg; std::getline(ss, seg, '/');)
    if (seg == "..") return why = "refused path: '..' is not allowed", fs::path();
  std::error_code ec;
  const fs::path r = fs::canonical(root, ec);
  if (ec) return status = 404, why = "no sessions directory " + root.string(), fs::path();
  fs::path p = fs::weakly_canonical(r / rel, ec);
  if (ec) return status = 404, why = "not found", fs::path();
  const std::string rs = r.string() + "/", ps = p.string();
  if (ps != r.string() && ps.compare(0, rs.size(), rs) != 0) return why = "refused path: outside the sessions directory", fs::path();
  if (fs::is_directory(p, ec)) p /= "index.html";
  if (!fs::is_regular_file(p, ec)) return status = 404, why = "not found", fs::path();
  status = 200;
  return p;
}

bool read_file(const fs::path& p, std::string& out) {
  std::ifstream f(p, std::ios::binary);
  if (!f) return false;
  std::ostringstream o;
  o << f.rdbuf();
  out = o.str();
  return true;
}

// Report directories (holding index.html) up to three levels under the sessions directory.
json list_reports(const fs::path& root) {
  json a = json::array();
  std::error_code ec;
  if (!fs::is_directory(root, ec)) return a;
  for (auto it = fs::recursive_directory_iterator(root, fs::directory_options::skip_permission_denied, ec);
       it != fs::recursive_directory_iterator() && a.size() < 200; it.increment(ec)) {
    if (ec) break;
    if (it.depth() > 2) {
      it.disable_recursion_pending();
      continue;
    }
    if (it->is_regular_file(ec) && it->path().filename() == "index.html")
      a.push_back(fs::relative(it->path().parent_path(), root, ec).string() + "/");
  }
  return a;
}

// ---------------------------------------------------------------------------------------

struct Control {
  std::string path;
  // Whether this process may open the control socket (its mode and group decide).
  bool available(std::string& why) const {
    const int fd = connect_unix(path, why);
    if (fd < 0) return false;
    ::close(fd);
    return true;
  }
};

void reply_json(httplib::Response& res, int status, const json& j) {
  res.status = status;
  res.set_header("Cache-Control", "no-store");
  res.set_content(j.dump(-1, ' ', false, json::error_handler_t::replace), "application/json");
}

std::string host_of(const std::string& host_header) {
  if (!host_header.empty() && host_header[0] == '[') return host_header.substr(1, host_header.find(']') - 1);
  return host_header.substr(0, host_header.rfind(':') == std::string::npos ? host_header.size() : host_header.rfind(':'));
}

}  // namespace

int run(const Options& o, std::ostream& out, std::ostream& err) {
  if (!is_loopback(o.host) && !o.allow_remote) {
    err << "nailforce view: refusing to listen on " << o.host
        << ": not a loopback address. The page has no login; open it through an SSH tunnel "
           "(ssh -L 8470:127.0.0.1:8470 rig, docs/view.md) or pass --allow-remote to serve it on the network\n";
    return 2;
  }
  // SIGINT/SIGTERM end the server; blocked here, before any thread exists, so only the
  // waiter below sees them. SIGPIPE: a browser that went away is a failed write.
  sigset_t mask;
  sigemptyset(&mask);
  sigaddset(&mask, SIGINT);
  sigaddset(&mask, SIGTERM);
  sigaddset(&mask, SIGPIPE);
  pthread_sigmask(SIG_BLOCK, &mask, nullptr);

  Hub hub;
  std::atomic<bool> stop{false};
  std::atomic<int> sse_clients{0};
  constexpr int kMaxSse = 8;
  const Control control{o.control_socket};
  auto sessions_dir = [&]() -> fs::path {
    if (!o.sessions_dir.empty()) return o.sessions_dir;
    std::lock_guard lk(hub.m);
    return hub.session_dir;
  };
  set_link(hub, false, "connecting to " + o.data_socket);

  httplib::Server svr;
  svr.new_task_queue = [] { return new httplib::ThreadPool(kMaxSse + 6); };
  svr.set_payload_max_length(64 * 1024);
  const bool check_host = !o.allow_remote;
  // DNS rebinding: a page elsewhere must not reach us through a name that resolves to
  // 127.0.0.1, so on loopback only loopback Host headers are served.
  svr.set_pre_routing_handler([check_host](const httplib::Request& req, httplib::Response& res) {
    if (check_host) {
      const std::string h = host_of(req.get_header_value("Host"));
      if (!h.empty() && !is_loopback(h)) {
        res.status = 403;
        res.set_content("forbidden host " + h + "\n", "text/plain");
        return httplib::Server::HandlerResponse::Handled;
      }
    }
    return httplib::Server::HandlerResponse::Unhandled;
  });

  if (const char* v = std::getenv("NAILFORCE_VIEW_ACCESS_LOG"); v && *v == '1')
    svr.set_logger([&err](const httplib::Request& req, const httplib::Response& res) {
      err << "view: " << req.method << " " << req.path << " " << res.status << " " << res.body.size() << "\n" << std::flush;
    });
  svr.Get("/", [](const httplib::Request&, httplib::Response& res) {
    res.set_header("Cache-Control", "no-store");
    res.set_content(kPageHtml, "text/html; charset=utf-8");
  });
  svr.Get("/js/chart.js", [&o](const httplib::Request&, httplib::Response& res) {
    std::string s;
    if (!read_file(o.chartjs, s)) {
      res.status = 404;
      res.set_content("// Chart.js not found at " + o.chartjs + " (Debian package libjs-chart.js)\n", "text/javascript");
      return;
    }
    res.set_header("Cache-Control", "max-age=3600");
    res.set_content(s, "text/javascript");
  });
  svr.Get("/frame.jpg", [&hub](const httplib::Request&, httplib::Response& res) {
    std::unique_lock lk(hub.m);
    res.set_header("Cache-Control", "no-store");
    if (hub.jpeg.empty()) {
      lk.unlock();
      res.status = 503;
      res.set_content("no frame yet (is server.preview_fps > 0?)\n", "text/plain");
      return;
    }
    res.set_header("X-Frame-Seq", std::to_string(hub.jpeg_seq));
    res.set_content(hub.jpeg, "image/jpeg");
  });
  svr.Get("/api/state", [&](const httplib::Request&, httplib::Response& res) {
    std::string why;
    const bool ctl = control.available(why);
    json j;
    {
      std::lock_guard lk(hub.m);
      auto parse = [](const std::string& s) { return s.empty() ? json(nullptr) : json::parse(s, nullptr, false); };
      j = {{"link", parse(hub.link.json)},
           {"status", parse(hub.status.json)},
           {"calibration", parse(hub.calib.json)},
           {"frame", parse(hub.frame.json)},
           {"predictions_received", hub.n_predictions},
           {"frames_received", hub.n_frames}};
    }
    j["control"] = {{"available", ctl}, {"message", ctl ? "" : why}};
    j["sessions_dir"] = sessions_dir().string();
    j["reports"] = list_reports(sessions_dir());
    j["max_hz"] = o.max_hz;
    reply_json(res, 200, j);
  });
  svr.Get(R"(/report/(.*))", [&](const httplib::Request& req, httplib::Response& res) {
    const fs::path root = sessions_dir();
    if (root.empty()) return reply_json(res, 404, {{"error", "the sessions directory is not known yet"}});
    int status = 0;
    std::string why;
    const fs::path p = resolve_under(root, req.matches[1].str(), status, why);
    std::string body;
    if (status != 200 || !read_file(p, body)) {
      res.status = status == 200 ? 404 : status;
      res.set_content(why.empty() ? "not found\n" : why + "\n", "text/plain");
      return;
    }
    res.set_header("X-Content-Type-Options", "nosniff");
    res.set_content(body, mime_for(p));
  });

  // Control: the page's buttons. Each opens the control socket as this process; when the
  // socket's mode or group does not let us, the answer is 403 and the page stays read-only.
  // The custom header forces a CORS preflight we never answer, so no other site's page
  // can post here.
  struct Route {
    const char* path;
    const char* cmd;
  };
  static const Route routes[] = {{"/control/calibrate/stop", "calibrate_stop"},
                                 {"/control/calibrate/clear", "calibrate_clear"},
                                 {"/control/record/start", "record_start"},
                                 {"/control/record/stop", "record_stop"},
                                 {"/control/tare", "tare"}};
  for (const Route& rt : routes) {
    const std::string cmd = rt.cmd;
    svr.Post(rt.path, [&control, cmd](const httplib::Request& req, httplib::Response& res) {
      if (req.get_header_value("X-Nailforce-View") != "1")
        return reply_json(res, 400, {{"error", "bad_request"}, {"message", "missing header X-Nailforce-View: 1"}});
      json body = json::object();
      if (!req.body.empty()) {
        body = json::parse(req.body, nullptr, false);
        if (!body.is_object()) return reply_json(res, 400, {{"error", "bad_request"}, {"message", "body must be a JSON object"}});
      }
      json r = {{"cmd", cmd}};
      if (cmd == "record_start") {
        for (const char* k : {"name", "meta"})
          if (body.contains(k)) r[k] = body[k];
      }
      try {
        client::Connection c(control.path);
        const json rep = c.request(r, 15000);
        return reply_json(res, 200, rep);
      } catch (const client::Failure& f) {
        if (f.rc == client::kExitDenied || f.rc == client::kExitNotRunning)
          return reply_json(res, 403, {{"error", "read_only"}, {"message", f.message}});
        return reply_json(res, 409, {{"error", "refused"}, {"message", f.message}});
      }
    });
  }

  svr.Get("/events", [&](const httplib::Request&, httplib::Response& res) {
    if (sse_clients.fetch_add(1) >= kMaxSse) {
      sse_clients.fetch_sub(1);
      res.status = 503;
      res.set_content("too many live views\n", "text/plain");
      return;
    }
    res.set_header("Cache-Control", "no-cache");
    res.set_header("X-Accel-Buffering", "no");
    struct Conn {
      uint64_t seen = 0;
      Clock::time_point last_write{};
      Clock::time_point last_any = Clock::now();
    };
    auto conn = std::make_shared<Conn>();
    const auto min_gap = std::chrono::microseconds(1'000'000 / std::max(1, o.max_hz));
    res.set_chunked_content_provider(
        "text/event-stream",
        [&hub, &stop, conn, min_gap](size_t, httplib::DataSink& sink) {
          std::string payload;
          {
            std::unique_lock lk(hub.m);
            hub.cv.wait_for(lk, std::chrono::seconds(1), [&] { return hub.gen > conn->seen || hub.stopping; });
            if (hub.stopping || stop) {
              lk.unlock();
              sink.done();
              return true;
            }
            if (hub.gen > conn->seen) {
              // At most one write per min_gap: whatever arrives meanwhile joins the next one.
              const auto due = conn->last_write + min_gap;
              if (Clock::now() < due) {
                lk.unlock();
                std::this_thread::sleep_until(due);
                lk.lock();
              }
              auto one = [&](const char* ev, const Hub::Item& it) {
                if (it.gen > conn->seen && !it.json.empty())
                  payload += std::string("event: ") + ev + "\ndata: " + it.json + "\n\n";
              };
              one("link", hub.link);
              one("status", hub.status);
              one("calibration", hub.calib);
              one("frame", hub.frame);
              // A new browser gets the last 5 s (150 at 30 fps), then everything new.
              std::string batch;
              const size_t first = conn->seen == 0 && hub.predictions.size() > 150 ? hub.predictions.size() - 150 : 0;
              for (size_t k = first; k < hub.predictions.size(); ++k) {
                const auto& p = hub.predictions[k];
                if (p.gen <= conn->seen) continue;
                batch += batch.empty() ? "[" : ",";
                batch += p.json;
              }
              if (!batch.empty()) payload += "event: prediction\ndata: " + batch + "]\n\n";
              for (const auto& e : hub.events)
                if (e.gen > conn->seen) payload += "event: daemon\ndata: " + e.json + "\n\n";
              conn->seen = hub.gen;
            }
          }
          const auto now = Clock::now();
          if (payload.empty()) {
            if (now - conn->last_any < std::chrono::seconds(10)) return true;
            payload = ": keepalive\n\n";  // also how a closed browser is noticed
          } else {
            conn->last_write = now;
          }
          conn->last_any = now;
          return sink.write(payload.data(), payload.size());
        },
        [&sse_clients](bool) { sse_clients.fetch_sub(1); });
  });

  int port = o.port;
  if (port == 0) {
    port = svr.bind_to_any_port(o.host);
    if (port < 0) {
      err << "nailforce view: cannot listen on " << o.host << " (any port)\n";
      return 1;
    }
  } else if (!svr.bind_to_port(o.host, port)) {
    err << "nailforce view: cannot listen on " << o.host << ":" << port << ": " << std::strerror(errno)
        << " (in use? pass --listen 127.0.0.1:PORT)\n";
    return 1;
  }
  const std::string shown_host = o.host.find(':') != std::string::npos ? "[" + o.host + "]" : o.host;
  out << "nailforce view: http://" << shown_host << ":" << port << "/ (data " << o.data_socket << ", control "
      << o.control_socket << ")" << std::endl;

  std::thread rd([&] { reader(hub, o.data_socket, stop); });
  std::thread waiter([&] {
    sigset_t m;
    sigemptyset(&m);
    sigaddset(&m, SIGINT);
    sigaddset(&m, SIGTERM);
    int sig = 0;
    sigwait(&m, &sig);
    stop = true;
    {
      std::lock_guard lk(hub.m);
      hub.stopping = true;
    }
    hub.cv.notify_all();
    svr.stop();
  });
  svr.listen_after_bind();
  if (!stop) {  // the server ended by itself: wake the waiter
    stop = true;
    pthread_kill(waiter.native_handle(), SIGTERM);
  }
  waiter.join();
  rd.join();
  return 0;
}

}  // namespace nf::view
