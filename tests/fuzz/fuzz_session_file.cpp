// The HDF5 session loader (session/session_h5.cpp, read_session_h5) on arbitrary
// bytes: the input is the file. Seed: a 3-frame 8×6 RGB session with forces and labels
// (tests/fuzz/corpus/session_file/, `nailforce import` of a hand-made directory). Whatever
// the bytes, read_session_h5 returns a session or throws nf::Error, and reading each frame
// of a returned session gives an image of the session's size and format or nf::Error;
// anything else (a crash, a sanitizer report, std::bad_alloc, another exception type) is
// a bug. A returned session's invariants are asserted: strictly increasing frame and force
// times, labels naming existing frames.
//
// The bytes go to one scratch file per process (fuzz_target.h write_scratch_file).
#include <cstdio>
#include <cstdlib>
#include <string>

#include "session/session.h"
#include "common/error.h"
#include "tests/fuzz/fuzz_target.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static const bool verbose = std::getenv("NF_FUZZ_VERBOSE") != nullptr;
  const std::string& path = nf::fuzz::write_scratch_file("session", data, size);
  try {
    const nf::session::Session s = nf::session::read_session_h5(path);
    for (size_t i = 1; i < s.frame_t_ns.size(); ++i)
      if (!(s.frame_t_ns[i] > s.frame_t_ns[i - 1])) std::abort();
    for (size_t i = 1; i < s.forces.size(); ++i)
      if (!(s.forces[i].t_ns > s.forces[i - 1].t_ns)) std::abort();
    for (const auto& l : s.labels)
      if (l.frame < 0 || size_t(l.frame) >= s.frame_count()) std::abort();
    if (!s.frames || s.frames->size() != s.frame_count()) std::abort();
    size_t ok = 0;
    for (size_t i = 0; i < s.frame_count() && i < 8; ++i) {
      try {
        const cv::Mat m = s.frames->read(i);
        if (m.cols != s.width || m.rows != s.height || m.channels() != s.channels) std::abort();
        ++ok;
      } catch (const nf::Error& e) {
        if (verbose) std::fprintf(stderr, "frame %zu: nf::Error: %s\n", i, e.what());
      }
    }
    if (verbose) std::fprintf(stderr, "session %dx%dx%d, %zu frames (%zu read), %zu forces, %zu labels\n", s.width,
                              s.height, s.channels, s.frame_count(), ok, s.forces.size(), s.labels.size());
  } catch (const nf::Error& e) {
    if (verbose) std::fprintf(stderr, "nf::Error: %s\n", e.what());
  }
  return 0;
}
