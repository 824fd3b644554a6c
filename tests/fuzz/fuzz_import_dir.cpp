// The import directory reader (session/import_dir.cpp: meta.json, frames.csv,
// forces.csv, then the frames' PNGs) on arbitrary contents. The input is split at the
// first two "\n--\n" into meta.json, frames.csv and forces.csv of one scratch directory;
// no PNG exists, so a reader that accepts all three must then refuse the missing frame.
// Property: nothing but nf::Error comes out, and a refusal names a file of the directory.
#include <unistd.h>

#include <cstring>
#include <filesystem>
#include <fstream>
#include <string>
#include <string_view>

#include "session/session.h"
#include "common/error.h"
#include "tests/fuzz/fuzz_target.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  namespace fs = std::filesystem;
  static const fs::path dir = fs::temp_directory_path() / ("nf-fuzz-import-" + std::to_string(getpid()));
  static const bool made = fs::create_directories(dir) || fs::is_directory(dir);
  (void)made;
  std::string_view in(reinterpret_cast<const char*>(data), size);
  std::string_view parts[3];
  for (int k = 0; k < 3; ++k) {
    const size_t cut = k < 2 ? in.find("\n--\n") : std::string_view::npos;
    parts[k] = in.substr(0, cut);
    in = cut == std::string_view::npos ? std::string_view() : in.substr(cut + 4);
  }
  const char* names[3] = {"meta.json", "frames.csv", "forces.csv"};
  for (int k = 0; k < 3; ++k) {
    std::ofstream out(dir / names[k], std::ios::binary | std::ios::trunc);
    out.write(parts[k].data(), std::streamsize(parts[k].size()));
  }
  try {
    (void)nf::session::read_import_dir(dir);
  } catch (const nf::Error& e) {
    if (std::strstr(e.what(), dir.c_str()) == nullptr) __builtin_trap();  // the message names the file
  }
  return 0;
}
