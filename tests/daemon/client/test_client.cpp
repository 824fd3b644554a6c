// nf::client::Connection against a real Unix socket served by a thread of the test: the
// hello and its checks, requests matched to their replies, and each way the daemon can
// refuse or fail, with the exit code the CLI then returns.
#include "daemon/client/connection.h"

#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <unistd.h>

#include <cstdlib>
#include <cstring>
#include <functional>
#include <string>
#include <thread>

#include <gtest/gtest.h>

namespace nf::client {
namespace {

// A listening socket in a fresh directory under /tmp (short, whatever the checkout's path),
// answering one connection with `script`.
class Peer {
 public:
  explicit Peer(std::function<void(int fd)> script) {
    char tmpl[] = "/tmp/nf-client-test-XXXXXX";
    dir_ = mkdtemp(tmpl);
    path_ = dir_ + "/s.sock";
    lfd_ = socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
    sockaddr_un a{};
    a.sun_family = AF_UNIX;
    std::strcpy(a.sun_path, path_.c_str());
    if (bind(lfd_, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0 || listen(lfd_, 4) != 0) std::abort();
    thread_ = std::thread([this, script] {
      const int fd = accept(lfd_, nullptr, nullptr);
      if (fd < 0) return;
      script(fd);
      ::close(fd);
    });
  }
  ~Peer() {
    ::shutdown(lfd_, SHUT_RDWR);
    thread_.join();
    ::close(lfd_);
    ::unlink(path_.c_str());
    ::rmdir(dir_.c_str());
  }
  const std::string& path() const { return path_; }

 private:
  std::string dir_, path_;
  int lfd_ = -1;
  std::thread thread_;
};

void put(int fd, const std::string& s) { ASSERT_EQ(::send(fd, s.data(), s.size(), MSG_NOSIGNAL), ssize_t(s.size())); }

std::string line(int fd) {
  std::string s;
  char c;
  while (recv(fd, &c, 1, 0) == 1 && c != '\n') s += c;
  return s;
}

const char* const kHello = "{\"type\":\"hello\",\"protocol\":1,\"commands\":[\"status\"]}\n";

int failure_rc(const std::function<void()>& f, std::string* message = nullptr) {
  try {
    f();
  } catch (const Failure& e) {
    if (message) *message = e.message;
    return e.rc;
  }
  return 0;
}

TEST(Client, NothingListeningIsNotRunningAndNamesThePath) {
  std::string why;
  EXPECT_EQ(failure_rc([] { Connection c("/tmp/nf-client-test-no-such-dir/data.sock"); }, &why), kExitNotRunning);
  EXPECT_NE(why.find("nailforced is not running"), std::string::npos) << why;
  EXPECT_NE(why.find("/tmp/nf-client-test-no-such-dir/data.sock"), std::string::npos) << why;
}

TEST(Client, APathTooLongForASocketIsRefusedBeforeConnecting) {
  std::string why;
  EXPECT_EQ(failure_rc([] { connect_unix("/tmp/" + std::string(200, 'x')); }, &why), kExitFailed);
  EXPECT_NE(why.find("socket path too long"), std::string::npos) << why;
}

TEST(Client, HelloIsReadAndRequestsGetTheirOwnReply) {
  Peer peer([](int fd) {
    put(fd, kHello);
    const auto req = nlohmann::json::parse(line(fd));
    EXPECT_EQ(req["cmd"], "status");
    // An event and another id's reply come first; the client must skip both.
    put(fd, "{\"type\":\"event\",\"event\":\"recording\"}\n");
    put(fd, "{\"type\":\"reply\",\"id\":999,\"state\":\"wrong\"}\n");
    put(fd, nlohmann::json{{"type", "reply"}, {"id", req["id"]}, {"state", "streaming"}}.dump() + "\n");
  });
  Connection c(peer.path());
  EXPECT_EQ(c.hello()["commands"][0], "status");
  const auto rep = c.request({{"cmd", "status"}});
  EXPECT_EQ(rep["state"], "streaming");
}

TEST(Client, AnErrorReplyIsAFailureWithItsCode) {
  Peer peer([](int fd) {
    put(fd, kHello);
    const auto req = nlohmann::json::parse(line(fd));
    put(fd, nlohmann::json{{"type", "error"}, {"id", req["id"]}, {"code", "busy"}, {"message", "a run is on"}}.dump() +
                "\n");
  });
  Connection c(peer.path());
  std::string why;
  EXPECT_EQ(failure_rc([&] { c.request({{"cmd", "calibrate_start"}}); }, &why), kExitFailed);
  EXPECT_EQ(c.last_error_code(), "busy");
  EXPECT_EQ(why, "nailforced refused calibrate_start: a run is on (busy)");
}

TEST(Client, TheDaemonsGroupRefusalIsAccessDenied) {
  Peer peer([](int fd) {
    put(fd, "{\"type\":\"error\",\"code\":\"not_permitted\",\"message\":\"not in group 'nf-control'\"}\n");
  });
  std::string why;
  EXPECT_EQ(failure_rc([&] { Connection c(peer.path()); }, &why), kExitDenied);
  EXPECT_NE(why.find("not in group 'nf-control'"), std::string::npos) << why;
}

TEST(Client, AnotherProtocolOrNoHelloIsRefused) {
  {
    Peer peer([](int fd) { put(fd, "{\"type\":\"hello\",\"protocol\":2}\n"); });
    std::string why;
    EXPECT_EQ(failure_rc([&] { Connection c(peer.path()); }, &why), kExitFailed);
    EXPECT_NE(why.find("protocol 2, this nailforce speaks 1"), std::string::npos) << why;
  }
  {
    Peer peer([](int fd) { put(fd, "{\"type\":\"status\"}\n"); });
    std::string why;
    EXPECT_EQ(failure_rc([&] { Connection c(peer.path()); }, &why), kExitFailed);
    EXPECT_NE(why.find("expected a hello message"), std::string::npos) << why;
  }
}

TEST(Client, ALineThatIsNotJsonAndAClosedSocketAreFailures) {
  {
    Peer peer([](int fd) { put(fd, "hello there\n"); });
    std::string why;
    EXPECT_EQ(failure_rc([&] { Connection c(peer.path()); }, &why), kExitFailed);
    EXPECT_NE(why.find("not JSON"), std::string::npos) << why;
  }
  {
    Peer peer([](int fd) {
      put(fd, kHello);
      line(fd);  // the request, then hang up without a reply
    });
    Connection c(peer.path());
    std::string why;
    EXPECT_EQ(failure_rc([&] { c.request({{"cmd", "status"}}); }, &why), kExitFailed);
    EXPECT_NE(why.find("closed the connection"), std::string::npos) << why;
  }
}

TEST(Client, TheRuntimeDirComesFromTheEnvironment) {
  ::setenv("NAILFORCE_RUNTIME_DIR", "/tmp/a:/tmp/b", 1);
  EXPECT_EQ(default_runtime_dir(), "/tmp/a");
  ::unsetenv("NAILFORCE_RUNTIME_DIR");
  ::setenv("RUNTIME_DIRECTORY", "/run/x", 1);
  EXPECT_EQ(default_runtime_dir(), "/run/x");
  ::unsetenv("RUNTIME_DIRECTORY");
  EXPECT_EQ(default_runtime_dir(), "/run/nailforce");
}

}  // namespace
}  // namespace nf::client
