#include "common/output_files.h"

#include <dirent.h>
#include <fcntl.h>
#include <pthread.h>
#include <signal.h>
#include <stdio.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <cstring>

#include "common/error.h"

namespace nf::out {

namespace {

// ---- The registry of live temporaries, readable from a signal handler ----------------
// Fixed, preallocated slots: registering copies the path in, the handler reads only slots
// marked live. No allocation, no locks.
constexpr int kSlots = 64;
constexpr size_t kPathMax = 4096;
struct Slot {
  std::atomic<int> state{0};  // 0 free, 1 being filled, 2 live
  bool directory = false;
  char path[kPathMax] = {};
};
Slot g_slots[kSlots];

int register_temp(const fs::path& p, bool directory) {
  const std::string& s = p.native();
  if (s.size() >= kPathMax) return -1;
  for (int i = 0; i < kSlots; ++i) {
    int expected = 0;
    if (!g_slots[i].state.compare_exchange_strong(expected, 1, std::memory_order_acquire)) continue;
    std::memcpy(g_slots[i].path, s.c_str(), s.size() + 1);
    g_slots[i].directory = directory;
    g_slots[i].state.store(2, std::memory_order_release);
    return i;
  }
  return -1;  // full: still removed on errors by the owner, only not on a signal
}

void unregister_temp(int slot) {
  if (slot >= 0) g_slots[slot].state.store(0, std::memory_order_release);
}

// Removes `name` (relative to `dirfd`): a file, or a directory with what it holds, `depth`
// levels deep. Only system calls: safe in a signal handler. Entries another thread adds
// while it runs are caught by the next pass.
void remove_tree_at(int dirfd, const char* name, int depth) {
  if (unlinkat(dirfd, name, 0) == 0 || errno == ENOENT) return;
  if (depth <= 0) return;
  for (int pass = 0; pass < 100; ++pass) {
    const int fd = openat(dirfd, name, O_RDONLY | O_DIRECTORY | O_NOFOLLOW | O_CLOEXEC);
    if (fd < 0) return;
    alignas(8) char buf[4096];
    for (;;) {
      const ssize_t n = getdents64(fd, buf, sizeof buf);
      if (n <= 0) break;
      for (ssize_t off = 0; off < n;) {
        const auto* d = reinterpret_cast<const struct dirent64*>(buf + off);
        off += d->d_reclen;
        const char* e = d->d_name;
        if (e[0] == '.' && (e[1] == 0 || (e[1] == '.' && e[2] == 0))) continue;
        remove_tree_at(fd, e, depth - 1);
      }
    }
    close(fd);
    if (unlinkat(dirfd, name, AT_REMOVEDIR) == 0 || errno != ENOTEMPTY) return;
  }
}

// Set by the first thread to enter the handler. A second signal (another Ctrl-C, a SIGTERM
// from systemd, or one delivered to another thread) must not end the process while the first
// is still removing temporaries: the handler stays installed, and a later entrant waits for
// the first to end the process.
std::atomic<int> g_cleaning{0};

extern "C" void remove_temporaries_and_die(int sig) {
  if (g_cleaning.exchange(1, std::memory_order_acq_rel) != 0) {
    for (;;) pause();  // the first entrant removes the temporaries and ends the process
  }
  for (Slot& s : g_slots) {
    if (s.state.load(std::memory_order_acquire) != 2) continue;
    if (s.directory) {
      remove_tree_at(AT_FDCWD, s.path, 4);
    } else {
      unlink(s.path);
    }
  }
  // The default action, then the signal again: it ends the process as the user asked (exit
  // status 128 + sig), once this thread unblocks it.
  struct sigaction dfl {};
  dfl.sa_handler = SIG_DFL;
  sigemptyset(&dfl.sa_mask);
  sigaction(sig, &dfl, nullptr);
  sigset_t set;
  sigemptyset(&set);
  sigaddset(&set, sig);
  raise(sig);
  pthread_sigmask(SIG_UNBLOCK, &set, nullptr);
  for (;;) pause();
}

std::string without_trailing_separators(const fs::path& p) {
  std::string s = p.string();
  while (s.size() > 1 && s.back() == '/') s.pop_back();
  return s;
}

// The absolute, lexically normal form of an output path, without trailing separators.
fs::path normal_target(const fs::path& target) {
  return fs::path(without_trailing_separators(fs::absolute(target).lexically_normal()));
}

std::string list_some(const std::vector<std::string>& names, size_t total) {
  std::string s;
  for (size_t i = 0; i < names.size(); ++i) s += (i ? ", " : "") + names[i];
  if (total > names.size()) s += " and more";
  return s;
}

[[noreturn]] void refuse(const fs::path& dir, const std::string& why) {
  throw Error(dir.string() + ": " + why);
}

}  // namespace

fs::path temp_name(const fs::path& target) {
  return fs::path(normal_target(target).string() + ".tmp-" + std::to_string(getpid()));
}

TempPath::TempPath(const fs::path& target, Kind kind) : target_(target), path_(temp_name(target)), kind_(kind) {
  slot_ = register_temp(path_, kind_ == Kind::directory);
}

TempPath::~TempPath() {
  if (!done_) {
    std::error_code ec;
    if (kind_ == Kind::directory) {
      fs::remove_all(path_, ec);
    } else {
      fs::remove(path_, ec);
    }
  }
  unregister_temp(slot_);
}

void TempPath::commit() {
  std::error_code ec;
  fs::rename(path_, normal_target(target_), ec);
  if (ec) throw Error(target_.string() + ": cannot put the written file in place (" + ec.message() + ")");
  keep();
}

void TempPath::keep() {
  done_ = true;
  unregister_temp(slot_);
  slot_ = -1;
}

std::string TempPath::name_target(const std::string& message) const {
  const std::string from = path_.string(), to = target_.string();
  std::string s = message;
  for (size_t at = s.find(from); at != std::string::npos; at = s.find(from, at + to.size())) {
    s.replace(at, from.size(), to);
  }
  return s;
}

void remove_temporaries_on_signals() {
  for (const int sig : {SIGINT, SIGTERM, SIGHUP}) {
    struct sigaction old {};
    if (sigaction(sig, nullptr, &old) == 0 && old.sa_handler == SIG_IGN) continue;  // e.g. nohup
    struct sigaction sa {};
    sa.sa_handler = remove_temporaries_and_die;
    sa.sa_flags = 0;  // not SA_RESETHAND: a second signal during the clean-up must not kill it
    sigemptyset(&sa.sa_mask);
    sigaddset(&sa.sa_mask, SIGINT);
    sigaddset(&sa.sa_mask, SIGTERM);
    sigaddset(&sa.sa_mask, SIGHUP);
    sigaction(sig, &sa, nullptr);
  }
}

void check_output_file(const fs::path& target, const std::vector<fs::path>& inputs) {
  if (target.empty()) throw Error("the output file name is empty");
  const std::string t = target.string();
  std::error_code ec;
  if (fs::is_directory(target, ec)) throw Error(t + ": is a directory; give the name of the file to write");
  if (!t.empty() && t.back() == '/') throw Error(t + ": names a directory; give the name of the file to write");
  const fs::path parent = target.parent_path().empty() ? fs::path(".") : target.parent_path();
  const std::string in_parent = target.parent_path().empty() ? "the current directory" : parent.string();
  if (!fs::is_directory(parent, ec)) throw Error(t + ": directory " + parent.string() + " does not exist");
  if (access(parent.c_str(), W_OK) != 0) {
    throw Error(t + ": cannot write in " + in_parent + " (" + std::strerror(errno) + ")");
  }
  for (const fs::path& in : inputs) {
    if (fs::exists(target, ec) && fs::exists(in, ec) && fs::equivalent(target, in, ec)) {
      throw Error(t + ": is also an input of this command (" + in.string() +
                  "); writing it would replace it: give another output name");
    }
  }
}

void write_file_atomically(const fs::path& target, const std::function<void(const fs::path& tmp)>& write) {
  check_output_file(target);
  TempPath t(target, TempPath::Kind::file);
  try {
    write(t.path());
  } catch (const fs::filesystem_error& e) {
    throw Error(t.name_target(target.string() + ": " + e.code().message() +
                              (e.path1().empty() ? "" : " (" + e.path1().string() + ")")));
  } catch (const Error& e) {
    throw Error(t.name_target(e.what()));
  }
  t.commit();
}

int write_file_errno(const fs::path& file, const void* data, size_t size, bool durable, bool* at_open,
                     unsigned mode) {
  if (at_open) *at_open = false;
  const int fd = open(file.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, mode_t(mode));
  if (fd < 0) {
    if (at_open) *at_open = true;
    return errno;
  }
  const char* p = static_cast<const char*>(data);
  size_t left = size;
  int err = 0;
  while (left > 0 && err == 0) {
    const ssize_t n = ::write(fd, p, left);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) err = n < 0 ? errno : ENOSPC;
    else p += n, left -= size_t(n);
  }
  if (err == 0 && durable && ::fsync(fd) != 0) err = errno;
  if (close(fd) != 0 && err == 0) err = errno;
  return err;
}

void write_file(const fs::path& file, const void* data, size_t size) {
  bool at_open = false;
  if (const int e = write_file_errno(file, data, size, false, &at_open))
    throw Error(file.string() + (at_open ? ": cannot create (" : ": cannot write (") + std::strerror(e) + ")");
}

void check_replaceable_dir(const fs::path& dir, const DirKind& kind) {
  const fs::path d = normal_target(dir);
  std::error_code ec;
  const fs::file_status st = fs::symlink_status(d, ec);
  if (!fs::exists(st)) return;
  const std::string new_dir = "write the " + kind.what + " to a new directory";
  if (fs::is_symlink(st)) refuse(dir, "is a symbolic link; refused, nothing deleted: " + new_dir);
  if (!fs::is_directory(st)) refuse(dir, "exists and is not a directory; refused, nothing changed: " + new_dir);
  // The current directory or one that holds it cannot be swapped away under the user.
  for (fs::path c = fs::current_path(ec); !ec && !c.empty(); c = c.parent_path()) {
    if (fs::equivalent(c, d, ec)) refuse(dir, "is the current directory or holds it; refused, nothing deleted: " + new_dir);
    if (c == c.parent_path()) break;
  }
  std::vector<std::string> foreign;
  size_t n_foreign = 0, n_entries = 0;
  bool marker = false;
  try {
    for (auto it = fs::recursive_directory_iterator(d); it != fs::recursive_directory_iterator(); ++it) {
      const fs::path rel = it->path().lexically_relative(d);
      const fs::file_status es = it->symlink_status();
      ++n_entries;
      if (rel == kind.marker && fs::is_regular_file(es)) {
        marker = true;
        continue;
      }
      const bool is_dir = fs::is_directory(es);
      if ((fs::is_regular_file(es) || is_dir) && kind.ours && kind.ours(rel, is_dir)) continue;
      if (is_dir) it.disable_recursion_pending();  // not ours: what it holds does not matter
      if (foreign.size() < 3) foreign.push_back(rel.string());
      if (++n_foreign > 3) break;
    }
  } catch (const fs::filesystem_error& e) {
    refuse(dir, "cannot look inside (" + e.code().message() + "); refused, nothing deleted: " + new_dir);
  }
  if (n_entries == 0) return;  // an empty directory: nothing to lose
  std::sort(foreign.begin(), foreign.end());
  if (!foreign.empty()) {
    if (marker) {
      refuse(dir, "an earlier " + kind.what + ", but it also holds " + list_some(foreign, n_foreign) +
                      ", which replacing it would delete; refused, nothing deleted: move them out or " + new_dir);
    }
    refuse(dir, "holds files that are not a nailforce " + kind.what + " (" + list_some(foreign, n_foreign) +
                    "); refused, nothing deleted: " + new_dir);
  }
  if (!marker && kind.require_marker) {
    refuse(dir, "has no " + kind.marker + " marker, so it is not known to be an earlier " + kind.what +
                    " (written by an older version?); refused, nothing deleted: remove it yourself or " + new_dir);
  }
}

void write_dir_atomically(const fs::path& dir, const DirKind& kind,
                          const std::function<void(const fs::path& tmp)>& write) {
  if (dir.empty()) throw Error("the output directory name is empty");
  check_replaceable_dir(dir, kind);
  const fs::path d = normal_target(dir);
  std::error_code ec;
  fs::create_directories(d.parent_path(), ec);
  if (ec) {
    throw Error(dir.string() + ": cannot create " + fs::path(without_trailing_separators(dir)).parent_path().string() +
                " (" + ec.message() + ")");
  }
  TempPath t(dir, TempPath::Kind::directory);
  if (!fs::create_directory(t.path(), ec)) {
    t.keep();  // not ours to remove
    if (ec) throw Error(dir.string() + ": cannot create (" + ec.message() + ")");
    throw Error(dir.string() + ": " + t.path().string() + " exists (left by an earlier run?); remove it and retry");
  }
  try {
    write(t.path());
    write_text_file(t.path() / kind.marker, kind.marker_text);
  } catch (const fs::filesystem_error& e) {
    throw Error(t.name_target(dir.string() + ": " + e.code().message() +
                              (e.path1().empty() ? "" : " (" + e.path1().string() + ")")));
  } catch (const Error& e) {
    throw Error(t.name_target(e.what()));
  }
  check_replaceable_dir(dir, kind);  // again: it may have changed while we wrote
  if (!fs::exists(fs::symlink_status(d, ec))) {
    if (::rename(t.path().c_str(), d.c_str()) != 0) {
      throw Error(dir.string() + ": cannot put the written directory in place (" + std::strerror(errno) + ")");
    }
    t.keep();
    return;
  }
  // Swap the new output and the earlier one in one step; the earlier one, now at the
  // temporary's name, is removed with it.
  if (renameat2(AT_FDCWD, t.path().c_str(), AT_FDCWD, d.c_str(), RENAME_EXCHANGE) == 0) return;
  if (errno != EINVAL && errno != ENOSYS && errno != EOPNOTSUPP) {
    throw Error(dir.string() + ": cannot put the written directory in place (" + std::strerror(errno) + ")");
  }
  // A file system without exchange: move the earlier output aside, then the new one in.
  TempPath old(fs::path(d.string() + ".old"), TempPath::Kind::directory);
  if (::rename(d.c_str(), old.path().c_str()) != 0) {
    old.keep();
    throw Error(dir.string() + ": cannot move the earlier " + kind.what + " aside (" + std::strerror(errno) + ")");
  }
  if (::rename(t.path().c_str(), d.c_str()) != 0) {
    const int e = errno;
    old.keep();  // never removed on a failure: it is the user's earlier output
    const bool back = ::rename(old.path().c_str(), d.c_str()) == 0;
    throw Error(dir.string() + ": cannot put the written directory in place (" + std::strerror(e) + ")" +
                (back ? "" : "; the earlier " + kind.what + " is at " + old.path().string()));
  }
  t.keep();
}

}  // namespace nf::out
