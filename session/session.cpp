#include "session/session.h"

#include "common/error.h"

namespace nf::session {

std::string Session::subject() const {
  auto it = meta.find("subject");
  if (it == meta.end()) return "";
  return it->is_string() ? it->get<std::string>() : it->dump();
}

Session open_session(const std::filesystem::path& path) {
  if (std::filesystem::is_directory(path)) return read_import_dir(path);
  if (!std::filesystem::exists(path)) {
    throw Error(path.string() + ": no such file or directory (expected an HDF5 session file or an "
                                "import directory)");
  }
  return read_session_h5(path);
}

}  // namespace nf::session
