// The model file loader (estimator/model_file.h, read_model) on arbitrary bytes: the input
// is the file. Seeds: 2×2 models, plain and with every optional field
// (tests/fuzz/corpus/model_file/). Whatever the bytes, read_model returns a model or throws
// nf::Error naming the file; anything else (a crash, a sanitizer report, std::bad_alloc,
// an exception of another type) is a bug. A returned model's matrices have the sizes its
// resolution says (read_model's own checks, asserted here).
//
// The bytes go to one scratch file per process (fuzz_target.h write_scratch_file).
// NF_FUZZ_VERBOSE=1 prints each input's outcome (to see that the seeds load).
#include <cstdio>
#include <cstdlib>
#include <string>

#include "common/error.h"
#include "estimator/model_file.h"
#include "tests/fuzz/fuzz_target.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static const bool verbose = std::getenv("NF_FUZZ_VERBOSE") != nullptr;
  const std::string& path = nf::fuzz::write_scratch_file("model", data, size);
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
