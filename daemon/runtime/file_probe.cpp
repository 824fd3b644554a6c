#include "daemon/runtime/file_probe.h"

#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <mutex>

#include "daemon/runtime/calibration.h"
#include "estimator/direction/atlas_file.h"
#include "common/error.h"
#include "estimator/model_file.h"

extern char** environ;

namespace nf::rt {

namespace {
std::mutex g_mu;
std::string g_exe;
}  // namespace

void set_probe_executable(std::string exe) {
  std::lock_guard lock(g_mu);
  g_exe = std::move(exe);
}

int run_probe(const std::string& kind, const std::string& path) {
  try {
    if (kind == "model") (void)read_model(path);
    else if (kind == "atlas") (void)direction::read_atlas(path);
    else if (kind == "calibration-session") read_calibration_session(path);
    else {
      std::fprintf(stderr, "--probe: kind '%s', expected model, atlas or calibration-session\n", kind.c_str());
      return 2;
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "%s", e.what());
    return 1;
  }
  return 0;
}

void probe_file(const std::string& kind, const std::filesystem::path& path, int timeout_ms) {
  std::string exe;
  {
    std::lock_guard lock(g_mu);
    exe = g_exe;
  }
  if (exe.empty()) return;
  int out[2];
  if (pipe2(out, O_CLOEXEC) != 0) throw Error(path.string() + ": probe: pipe: " + std::strerror(errno));
  posix_spawn_file_actions_t fa;
  posix_spawn_file_actions_init(&fa);
  posix_spawn_file_actions_adddup2(&fa, out[1], STDERR_FILENO);
  posix_spawn_file_actions_addopen(&fa, STDOUT_FILENO, "/dev/null", O_WRONLY, 0);
  posix_spawnattr_t attr;
  posix_spawnattr_init(&attr);
  // The daemon blocks signals for its signalfd; the child starts with none blocked and
  // default dispositions.
  sigset_t none, all;
  sigemptyset(&none);
  sigfillset(&all);
  posix_spawnattr_setsigmask(&attr, &none);
  posix_spawnattr_setsigdefault(&attr, &all);
  posix_spawnattr_setflags(&attr, POSIX_SPAWN_SETSIGMASK | POSIX_SPAWN_SETSIGDEF);
  const std::string p = path.string();
  char* argv[] = {const_cast<char*>(exe.c_str()), const_cast<char*>("--probe"), const_cast<char*>(kind.c_str()),
                  const_cast<char*>(p.c_str()), nullptr};
  pid_t pid = -1;
  const int rc = posix_spawn(&pid, exe.c_str(), &fa, &attr, argv, environ);
  posix_spawn_file_actions_destroy(&fa);
  posix_spawnattr_destroy(&attr);
  close(out[1]);
  if (rc != 0) {
    close(out[0]);
    throw Error(p + ": probe: cannot run " + exe + ": " + std::strerror(rc));
  }
  std::string msg;
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::milliseconds(timeout_ms);
  bool timed_out = false;
  for (;;) {
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now()).count();
    if (left <= 0) {
      timed_out = true;
      break;
    }
    pollfd pf{out[0], POLLIN, 0};
    const int n = poll(&pf, 1, int(left));
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) continue;
    char buf[1024];
    const ssize_t r = read(out[0], buf, sizeof buf);
    if (r > 0) {
      if (msg.size() < 4096) msg.append(buf, size_t(r));
      continue;
    }
    if (r < 0 && errno == EINTR) continue;
    break;  // EOF: the child has exited (or closed stderr)
  }
  close(out[0]);
  if (timed_out) kill(pid, SIGKILL);
  int status = 0;
  while (waitpid(pid, &status, 0) < 0 && errno == EINTR) {
  }
  // A model or atlas that is refused leaves the loaded one in place; a session is not used.
  const std::string kept = kind == "calibration-session" ? "not used" : "the current " + kind + " stays";
  if (timed_out)
    throw Error(p + ": reading the " + kind + " file did not finish within " + std::to_string(timeout_ms / 1000) +
                " s (the HDF5 library loops on a damaged file); refused, " + kept);
  if (WIFSIGNALED(status))
    throw Error(p + ": the HDF5 library crashed reading this " + kind + " file (signal " +
                std::to_string(WTERMSIG(status)) + ", " + strsignal(WTERMSIG(status)) +
                "): the file is damaged; refused, " + kept);
  if (!WIFEXITED(status) || WEXITSTATUS(status) != 0) {
    while (!msg.empty() && (msg.back() == '\n' || msg.back() == '\r')) msg.pop_back();
    throw Error(msg.empty() ? p + ": refused by the " + kind + " reader (exit " + std::to_string(WEXITSTATUS(status)) + ")"
                            : msg);
  }
}

}  // namespace nf::rt
