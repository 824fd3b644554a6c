#pragma once
// Writing outputs without losing or half-writing anything (issue 15).
//
// Every output is built under a temporary name next to it ("<target>.tmp-<pid>") and renamed
// into place when complete. The temporary is removed on every error, and on SIGINT / SIGTERM
// / SIGHUP once a program calls remove_temporaries_on_signals(). Messages name the path the
// user gave, never the temporary.
//
// An output directory (a report, a phantom session) replaces an existing one only while
// that holds nothing but an earlier output of the same kind, recognised by a marker file
// the writer puts in every such directory; anything else is refused and nothing is deleted.
#include <cstddef>
#include <filesystem>
#include <functional>
#include <string>
#include <vector>

namespace nf::out {

namespace fs = std::filesystem;

// "<target>.tmp-<pid>" beside `target` (trailing separators of `target` ignored).
fs::path temp_name(const fs::path& target);

// A registered temporary: removed (a file, or a directory with what it holds) when this
// goes out of scope without keep(), and by the signal handler while it lives. Creates
// nothing itself.
class TempPath {
 public:
  enum class Kind { file, directory };
  TempPath(const fs::path& target, Kind kind);
  ~TempPath();
  TempPath(const TempPath&) = delete;
  TempPath& operator=(const TempPath&) = delete;

  const fs::path& path() const { return path_; }
  const fs::path& target() const { return target_; }
  // Renames the temporary file onto the target (replacing a file there); throws nf::Error
  // naming the target if that fails, and the temporary is then removed.
  void commit();
  // The caller moved the temporary away itself: forget it.
  void keep();
  // `message` with every mention of the temporary replaced by the target.
  std::string name_target(const std::string& message) const;

 private:
  fs::path target_, path_;
  Kind kind_;
  int slot_ = -1;
  bool done_ = false;
};

// Installs handlers for SIGINT, SIGTERM and SIGHUP that remove every live temporary (with
// unlink(2) / rmdir(2) only: async-signal-safe) and then end the process by the same signal
// (so a shell sees 130 for Ctrl-C). A signal ignored when the program started stays ignored.
void remove_temporaries_on_signals();

// Refuses, with an nf::Error naming `target`, an output file that is an existing directory,
// one whose directory is missing or not writable, and one that is the same file as one of
// `inputs` (the command would replace what it reads).
void check_output_file(const fs::path& target, const std::vector<fs::path>& inputs = {});

// Writes `target` by write(temporary path), then renames it into place. On any exception the
// temporary is removed and the error passes on as an nf::Error naming `target`.
void write_file_atomically(const fs::path& target, const std::function<void(const fs::path& tmp)>& write);

// Writes `size` bytes at `data` to `file` (created or truncated with `mode` before the
// umask), fsync'd before the close when `durable`, and closes it. Returns 0, or the errno of
// the step that failed (a write that makes no progress is ENOSPC); *at_open says whether
// that step was the open. For callers that word their own messages.
int write_file_errno(const fs::path& file, const void* data, size_t size, bool durable = false,
                     bool* at_open = nullptr, unsigned mode = 0666);

// Writes `size` bytes at `data` (or `text`) to `file` (created or truncated) and closes it;
// nf::Error naming `file` with the system's reason ("No space left on device") if any step
// fails.
void write_file(const fs::path& file, const void* data, size_t size);
inline void write_text_file(const fs::path& file, const std::string& text) {
  write_file(file, text.data(), text.size());
}
inline void write_text_atomically(const fs::path& target, const std::string& text) {
  write_file_atomically(target, [&](const fs::path& tmp) { write_text_file(tmp, text); });
}

// A kind of output directory that a command builds whole and may replace.
struct DirKind {
  std::string what;    // "report", for messages
  std::string marker;  // ".nailforce-report": written into every such directory
  std::string marker_text;  // its content
  // Whether `rel` (a path inside the directory, e.g. "fx.png" or "frames/000001.png")
  // is something this command writes there.
  std::function<bool(const fs::path& rel, bool is_directory)> ours;
  // Without it, a directory holding only entries `ours` accepts may be replaced too (for
  // outputs written before the marker existed).
  bool require_marker = true;
};

// Throws nf::Error naming `dir` unless it is absent, an empty directory, or a directory that
// holds only an earlier output of this kind (the marker, and entries `ours` accepts). The
// message says why and what to do (a new directory).
void check_replaceable_dir(const fs::path& dir, const DirKind& kind);

// Builds `dir`: checks it (check_replaceable_dir), creates "<dir>.tmp-<pid>" (and missing
// parent directories), runs write(temporary) on it, adds the marker, and swaps it into
// place (rename, or an atomic exchange with the earlier output, which is then removed).
// On any exception the temporary is removed, `dir` is as it was, and the error passes on as
// an nf::Error naming `dir`.
void write_dir_atomically(const fs::path& dir, const DirKind& kind,
                          const std::function<void(const fs::path& tmp)>& write);

}  // namespace nf::out
