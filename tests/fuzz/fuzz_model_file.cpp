// The model file loader (estimator/model_file.h, read_model) on arbitrary bytes: the input
// is the file. Seeds: 2×2 models, plain and with every optional field
// (tests/fuzz/corpus/model_file/). Whatever the bytes, read_model returns a model or throws
// nf::Error naming the file; anything else (a crash, a sanitizer report, std::bad_alloc,
// an exception of another type) is a bug. A returned model's matrices have the sizes its
// resolution says (read_model's own checks, asserted here).
//
// The bytes go to one file per process in /dev/shm (tmpfs: no disk I/O; HDF5 opens files
// by name and refuses /proc/self/fd/N of a memfd). NF_FUZZ_VERBOSE=1 prints each input's outcome (to see
// that the seeds load).
#include <fcntl.h>
#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <string>

#include "estimator/error.h"
#include "estimator/model_file.h"
#include "tests/fuzz/fuzz_target.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static const bool verbose = std::getenv("NF_FUZZ_VERBOSE") != nullptr;
  static const std::string path = [] {
    const char* dir = access("/dev/shm", W_OK) == 0 ? "/dev/shm" : "/tmp";
    return std::string(dir) + "/nf-fuzz-model-" + std::to_string(getpid()) + ".h5";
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
  try {
    const nf::ModelFile m = nf::read_model(path);
    const auto n = Eigen::Index(m.model.rows) * m.model.cols;
    if (m.model.a.rows() != n || m.model.R.rows() != n || m.model.R.cols() != n || m.model.C.cols() != n)
      std::abort();
    if (verbose) std::fprintf(stderr, "model %dx%d, method %s\n", m.model.rows, m.model.cols, m.method.c_str());
  } catch (const nf::Error& e) {
    if (verbose) std::fprintf(stderr, "nf::Error: %s\n", e.what());
  }
  return 0;
}
