// Writing outputs (common/output_files.h, issue 15 items 1 and 6): what an output
// directory may replace, temporaries on errors and on signals, messages naming the target.
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <fstream>
#include <set>
#include <sstream>

#include "common/error.h"
#include "common/output_files.h"
#include "session_fixture.h"

namespace nf::out {
namespace {

using session::testing::error_of;
using session::testing::TempDir;
using session::testing::write_file;

DirKind test_kind(bool require_marker = true) {
  return {"report", ".nailforce-test", "marker\n",
          [](const fs::path& rel, bool is_dir) { return !is_dir && (rel == "a.txt" || rel == "b.txt"); },
          require_marker};
}

std::string read(const fs::path& p) {
  std::ifstream in(p);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

// Every entry (relative path) under `d`, and the files' contents: what must not change.
std::set<std::string> snapshot(const fs::path& d) {
  std::set<std::string> s;
  for (const auto& e : fs::recursive_directory_iterator(d)) {
    std::string r = e.path().lexically_relative(d).string();
    if (e.is_regular_file()) r += "=" + read(e.path());
    s.insert(r);
  }
  return s;
}

bool any_temporary(const fs::path& d) {
  for (const auto& e : fs::directory_iterator(d))
    if (e.path().filename().string().find(".tmp-") != std::string::npos) return true;
  return false;
}

TEST(OutputDir, ADirectoryWithOtherFilesIsRefusedAndKept) {
  // The issue's case: `report v/model.h5 S -o v` deleted the model and the user's notes.
  TempDir d("outdir");
  const fs::path v = d.p / "v";
  fs::create_directories(v);
  write_file(v / "model.h5", "the model");
  write_file(v / "notes.txt", "notes");
  const auto before = snapshot(v);
  bool wrote = false;
  const std::string e = error_of([&] {
    write_dir_atomically(v, test_kind(), [&](const fs::path& tmp) { write_file(tmp / "a.txt", "new"), wrote = true; });
  });
  EXPECT_NE(e.find(v.string() + ": holds files that are not a nailforce report (model.h5, notes.txt)"),
            std::string::npos) << e;
  EXPECT_NE(e.find("write the report to a new directory"), std::string::npos) << e;
  EXPECT_FALSE(wrote);  // refused before any work
  EXPECT_EQ(snapshot(v), before);
  EXPECT_FALSE(any_temporary(d.p));
}

TEST(OutputDir, AFileTheCurrentDirectoryAndASymlinkAreRefused) {
  TempDir d("outdir");
  write_file(d.p / "afile", "keep me");
  EXPECT_NE(error_of([&] { check_replaceable_dir(d.p / "afile", test_kind()); }).find("exists and is not a directory"),
            std::string::npos);
  EXPECT_EQ(read(d.p / "afile"), "keep me");
  fs::create_directories(d.p / "real");
  fs::create_symlink(d.p / "real", d.p / "link");
  EXPECT_NE(error_of([&] { check_replaceable_dir(d.p / "link", test_kind()); }).find("symbolic link"),
            std::string::npos);
  const fs::path cwd = fs::current_path();
  fs::current_path(d.p / "real");
  const std::string e = error_of([&] { check_replaceable_dir(".", test_kind()); });
  const std::string up = error_of([&] { check_replaceable_dir("..", test_kind()); });
  fs::current_path(cwd);
  EXPECT_NE(e.find(".: is the current directory"), std::string::npos) << e;
  EXPECT_NE(up.find("is the current directory or holds it"), std::string::npos) << up;
}

TEST(OutputDir, AnEarlierOutputIsReplacedOnlyWhileItHoldsNothingElse) {
  TempDir d("outdir");
  const fs::path r = d.p / "r";
  auto writer = [](const std::string& text) {
    return [text](const fs::path& tmp) { write_file(tmp / "a.txt", text); };
  };
  write_dir_atomically(r, test_kind(), writer("first"));  // new
  EXPECT_EQ(read(r / "a.txt"), "first");
  EXPECT_EQ(read(r / ".nailforce-test"), "marker\n");
  write_file(r / "b.txt", "an older run's file");
  write_dir_atomically(r.string() + "/", test_kind(), writer("second"));  // trailing slash too
  EXPECT_EQ(read(r / "a.txt"), "second");
  EXPECT_FALSE(fs::exists(r / "b.txt"));  // the earlier output went as a whole
  write_file(r / "mine.txt", "the user's");
  const auto before = snapshot(r);
  const std::string e = error_of([&] { write_dir_atomically(r, test_kind(), writer("third")); });
  EXPECT_NE(e.find("an earlier report, but it also holds mine.txt"), std::string::npos) << e;
  EXPECT_EQ(snapshot(r), before);
  fs::remove(r / "mine.txt");
  fs::remove(r / ".nailforce-test");  // an output of an older version: no marker
  const std::string m = error_of([&] { write_dir_atomically(r, test_kind(), writer("fourth")); });
  EXPECT_NE(m.find("has no .nailforce-test marker"), std::string::npos) << m;
  write_dir_atomically(r, test_kind(false), writer("fifth"));  // a kind that accepts that
  EXPECT_EQ(read(r / "a.txt"), "fifth");
  fs::create_directories(d.p / "empty");
  write_dir_atomically(d.p / "empty", test_kind(), writer("into an empty one"));
  EXPECT_EQ(read(d.p / "empty" / "a.txt"), "into an empty one");
  EXPECT_FALSE(any_temporary(d.p));
}

TEST(OutputDir, AFailedWriteLeavesTheEarlierOutputAndNoTemporaryAndNamesTheTarget) {
  TempDir d("outdir");
  const fs::path r = d.p / "r";
  write_dir_atomically(r, test_kind(), [](const fs::path& tmp) { write_file(tmp / "a.txt", "good"); });
  const auto before = snapshot(r);
  const std::string e = error_of([&] {
    write_dir_atomically(r, test_kind(), [](const fs::path& tmp) {
      write_file(tmp / "a.txt", "half");
      throw Error((tmp / "b.txt").string() + ": cannot write (No space left on device)");
    });
  });
  EXPECT_EQ(e, (r / "b.txt").string() + ": cannot write (No space left on device)");
  EXPECT_EQ(snapshot(r), before);
  EXPECT_FALSE(any_temporary(d.p));
}

TEST(OutputFile, ADirectoryOrTheInputIsRefusedAFailureKeepsTheOldFile) {
  TempDir d("outfile");
  fs::create_directories(d.p / "dir");
  write_file(d.p / "dir" / "x", "keep");
  const std::string e = error_of([&] { write_text_atomically(d.p / "dir", "data"); });
  EXPECT_NE(e.find((d.p / "dir").string() + ": is a directory"), std::string::npos) << e;
  EXPECT_EQ(read(d.p / "dir" / "x"), "keep");
  EXPECT_NE(error_of([&] { write_text_atomically(d.p / "none" / "f.csv", "x"); }).find("does not exist"),
            std::string::npos);
  write_file(d.p / "in.h5", "input");
  EXPECT_NE(error_of([&] { check_output_file(d.p / "in.h5", {d.p / "in.h5"}); }).find("is also an input"),
            std::string::npos);

  write_file(d.p / "p.csv", "old");
  const std::string f = error_of([&] {
    write_file_atomically(d.p / "p.csv", [](const fs::path& tmp) {
      write_file(tmp, "half");
      throw Error(tmp.string() + ": cannot write (No space left on device)");
    });
  });
  EXPECT_EQ(f, (d.p / "p.csv").string() + ": cannot write (No space left on device)");
  EXPECT_EQ(read(d.p / "p.csv"), "old");
  EXPECT_FALSE(any_temporary(d.p));
  write_text_atomically(d.p / "p.csv", "new");
  EXPECT_EQ(read(d.p / "p.csv"), "new");
}

TEST(OutputFile, WritingToAFullDeviceIsAnErrorNamingTheFile) {
  if (!fs::exists("/dev/full")) GTEST_SKIP() << "no /dev/full";
  const std::string e = error_of([] { write_text_file("/dev/full", std::string(100000, 'x')); });
  EXPECT_EQ(e, "/dev/full: cannot write (No space left on device)");
}

// A child that registers a temporary file and a temporary directory tree, then gets `sig`.
void die_by_signal_with_temporaries(const fs::path& d, int sig) {
  remove_temporaries_on_signals();
  TempPath f(d / "out.h5", TempPath::Kind::file);
  TempPath t(d / "report", TempPath::Kind::directory);
  write_file(f.path(), "half a file");
  fs::create_directories(t.path() / "frames" / "deeper");
  for (int i = 0; i < 300; ++i) write_file(t.path() / "frames" / (std::to_string(i) + ".png"), "x");
  write_file(t.path() / "frames" / "deeper" / "y", "y");
  write_file(d / "ready", "");
  raise(sig);
  _exit(3);  // not reached: the handler ends the process by the signal
}

TEST(TempPath, SigintAndSigtermRemoveTheTemporariesAndEndByTheSignal) {
  for (const int sig : {SIGINT, SIGTERM}) {
    TempDir d("tmpsig");
    const pid_t pid = fork();
    ASSERT_GE(pid, 0);
    if (pid == 0) die_by_signal_with_temporaries(d.p, sig);
    int status = 0;
    ASSERT_EQ(waitpid(pid, &status, 0), pid);
    ASSERT_TRUE(fs::exists(d.p / "ready"));
    ASSERT_TRUE(WIFSIGNALED(status)) << "status " << status;
    EXPECT_EQ(WTERMSIG(status), sig);  // a shell shows 130 / 143
    EXPECT_FALSE(any_temporary(d.p)) << "signal " << sig;
  }
}

TEST(TempPath, RemovedWhenItGoesOutOfScopeUnlessKept) {
  TempDir d("tmpscope");
  {
    TempPath t(d.p / "x.h5", TempPath::Kind::file);
    write_file(t.path(), "partial");
    EXPECT_EQ(t.path().filename(), "x.h5.tmp-" + std::to_string(getpid()));
    EXPECT_EQ(t.name_target("cannot write " + t.path().string() + ":/R"), "cannot write " + (d.p / "x.h5").string() + ":/R");
  }
  EXPECT_FALSE(any_temporary(d.p));
  {
    TempPath t(d.p / "y.h5", TempPath::Kind::file);
    write_file(t.path(), "whole");
    t.commit();
  }
  EXPECT_EQ(read(d.p / "y.h5"), "whole");
}

}  // namespace
}  // namespace nf::out
