#pragma once
// One fuzz target = one LLVMFuzzerTestOneInput in its own file. Built two ways
// (tests/fuzz/CMakeLists.txt): with clang's libFuzzer by scripts/fuzz, and with any
// compiler against replay_main.cpp, which runs the checked-in corpus and every crash
// found so far (tests/fuzz/regressions/<target>/) as an ordinary CTest test.
//
// A target must never abort on bad input: parsers answer nullopt, an error code, or
// throw nf::Error, which the target catches. Anything else (a crash, a sanitizer
// report, an uncaught exception of another type) is a bug.
#include <fcntl.h>
#include <unistd.h>

#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <string>

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size);

namespace nf::fuzz {

// For targets whose input is a whole file that a library opens by name (HDF5 refuses
// /proc/self/fd/N of a memfd): writes the bytes to one scratch file per process and tag,
// in /dev/shm when writable (tmpfs: no disk I/O), removed at exit. Returns its path.
inline const std::string& write_scratch_file(const char* tag, const uint8_t* data, size_t size) {
  static const std::string path = [tag] {
    const char* dir = access("/dev/shm", W_OK) == 0 ? "/dev/shm" : "/tmp";
    return std::string(dir) + "/nf-fuzz-" + tag + "-" + std::to_string(getpid()) + ".h5";
  }();
  static const int cleanup = std::atexit([] { unlink(path.c_str()); });
  (void)cleanup;
  const int fd = open(path.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0600);
  if (fd < 0) std::abort();
  for (size_t off = 0; off < size;) {
    const ssize_t n = write(fd, data + off, size - off);
    if (n <= 0) std::abort();
    off += size_t(n);
  }
  close(fd);
  return path;
}

}  // namespace nf::fuzz
