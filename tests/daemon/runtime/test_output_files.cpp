// Files the daemon writes into its session directory (daemon/runtime/output_files.h), on a
// real full disk: a small tmpfs mounted in a private mount namespace (a forked child, so
// the test process keeps its own mounts). Skipped where namespaces are not available.
#include <sched.h>
#include <sys/mount.h>
#include <sys/wait.h>
#include <unistd.h>

#include <fstream>
#include <string>

#include <gtest/gtest.h>

#include "daemon/runtime/output_files.h"
#include "common/error.h"

namespace nf::rt {
namespace {

namespace fs = std::filesystem;

std::string read_all(const fs::path& p) {
  std::ifstream in(p);
  std::string s, line;
  while (std::getline(in, line)) s += line + "\n";
  return s;
}

// Runs `body` in a child with a SIZE tmpfs on DIR; its exit code (77: no namespace).
int on_small_tmpfs(const fs::path& dir, const char* size, int (*body)(const fs::path&)) {
  const pid_t pid = fork();
  if (pid == 0) {
    if (unshare(CLONE_NEWNS) != 0 && unshare(CLONE_NEWUSER | CLONE_NEWNS) != 0) _exit(77);
    if (mount("none", "/", nullptr, MS_REC | MS_PRIVATE, nullptr) != 0) _exit(77);
    if (mount("tmpfs", dir.c_str(), "tmpfs", 0, size) != 0) _exit(77);
    _exit(body(dir));
  }
  int status = 0;
  waitpid(pid, &status, 0);
  return WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
}

int full_disk_keeps_the_old_state(const fs::path& dir) {
  const fs::path state = dir / "s.calib.json";
  const std::string good = "{\"completed\": false, \"done\": 11}\n";
  write_text_atomically(state, good);
  {
    std::ofstream fill(dir / "fill", std::ios::binary);
    const std::string block(4096, '\0');
    for (int i = 0; i < 1000 && fill; ++i) fill.write(block.data(), std::streamsize(block.size()));
  }
  try {
    write_text_atomically(state, "{\"completed\": false, \"done\": 12}\n");
    return 1;  // no error on a full disk
  } catch (const Error& e) {
    if (std::string(e.what()) != state.string() + ": cannot write: No space left on device (the previous version is kept)")
      return 2;
  }
  if (read_all(state) != good) return 3;        // the previous state, whole
  if (fs::exists(dir / "s.calib.json.tmp")) return 4;  // no temporary left
  return 0;
}

TEST(OutputFiles, AFullDiskKeepsThePreviousStateWhole) {
  // Issue 15 hostile pass: the calibration run state was written through an ofstream
  // checked before its buffer reached the disk, then renamed into place: on a full disk an
  // empty file replaced the run state (and --resume could not read it).
  const fs::path dir = fs::temp_directory_path() / ("nf-output-files-" + std::to_string(getpid()));
  fs::remove_all(dir);
  fs::create_directories(dir);
  const int rc = on_small_tmpfs(dir, "size=64k", full_disk_keeps_the_old_state);
  fs::remove_all(dir);
  if (rc == 77) GTEST_SKIP() << "no private mount namespace here";
  EXPECT_EQ(rc, 0) << "1: no error, 2: wrong message, 3: state not kept, 4: temporary left";
}

TEST(OutputFiles, FreeStemSkipsEveryTakenOutput) {
  const fs::path dir = fs::temp_directory_path() / ("nf-output-stem-" + std::to_string(getpid()));
  fs::remove_all(dir);
  fs::create_directories(dir / "calib-S00-T.report");
  EXPECT_EQ(free_stem(dir, "calib-S00-T", {".h5", ".report"}), "calib-S00-T-2");
  std::ofstream(dir / "calib-S00-T-2.h5") << "x";
  EXPECT_EQ(free_stem(dir, "calib-S00-T", {".h5", ".report"}), "calib-S00-T-3");
  EXPECT_EQ(free_stem(dir, "other", {".h5"}), "other");
  EXPECT_EQ(output_dir_problem(dir / "new" / "sub"), "");
  EXPECT_TRUE(fs::is_directory(dir / "new" / "sub"));
  std::ofstream(dir / "plain") << "x";
  EXPECT_NE(output_dir_problem(dir / "plain"), "");
  fs::remove_all(dir);
}

}  // namespace
}  // namespace nf::rt
