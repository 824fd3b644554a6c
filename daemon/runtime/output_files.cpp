#include "daemon/runtime/output_files.h"

#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <system_error>

#include "common/error.h"
#include "common/output_files.h"

namespace nf::rt {

namespace fs = std::filesystem;

std::string output_dir_problem(const fs::path& dir) {
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec) return dir.string() + ": cannot create the directory: " + ec.message();
  if (!fs::is_directory(dir, ec)) return dir.string() + ": not a directory";
  // access() answers for the caller's real credentials, and EROFS even for root.
  if (::access(dir.c_str(), W_OK | X_OK) != 0)
    return dir.string() + ": cannot write files there: " + std::strerror(errno);
  return "";
}

std::string free_stem(const fs::path& dir, const std::string& stem, const std::vector<std::string>& suffixes) {
  for (int k = 1; k < 100; ++k) {
    const std::string s = k == 1 ? stem : stem + "-" + std::to_string(k);
    bool taken = false;
    for (const std::string& suf : suffixes) {
      std::error_code ec;
      taken |= fs::exists(fs::symlink_status(dir / (s + suf), ec));
    }
    if (!taken) return s;
  }
  return "";
}

void write_text_atomically(const fs::path& path, const std::string& text) {
  const fs::path tmp = path.string() + ".tmp";
  bool at_open = false;
  int err = out::write_file_errno(tmp, text.data(), text.size(), /*durable=*/true, &at_open, 0644);
  if (at_open) throw Error(path.string() + ": cannot write (" + tmp.filename().string() + "): " + std::strerror(err));
  if (err == 0 && ::rename(tmp.c_str(), path.c_str()) != 0) err = errno;
  if (err != 0) {
    ::unlink(tmp.c_str());
    throw Error(path.string() + ": cannot write: " + std::strerror(err) + " (the previous version is kept)");
  }
}

}  // namespace nf::rt
