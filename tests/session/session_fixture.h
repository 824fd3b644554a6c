#pragma once
// Small import directories written by the tests themselves: a few gray-gradient frames
// and a 500 Hz force stream, enough to exercise parsing and the file formats.
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <functional>
#include <string>

#include <opencv2/core.hpp>

#include "session/image_io.h"
#include "common/error.h"

namespace nf::session::testing {

namespace fs = std::filesystem;

struct TempDir {
  fs::path p;
  explicit TempDir(const std::string& tag) {
    p = fs::temp_directory_path() / ("nf-" + tag + "-" + std::to_string(getpid()));
    fs::remove_all(p);
    fs::create_directories(p);
  }
  ~TempDir() { fs::remove_all(p); }
};

inline std::string frame_name(int i) {
  char b[32];
  std::snprintf(b, sizeof b, "%06d.png", i);
  return b;
}

// frames: n frames 32x24 RGB at 30 fps from t0; forces: 500 Hz spanning all of them.
inline void write_import_dir(const fs::path& d, int n = 5, int type = CV_8UC3) {
  fs::create_directories(d / "frames");
  std::ofstream fr(d / "frames.csv");
  fr << "frame,t_ns\n";
  const int64_t t0 = 1'000'000'000, period = 33'333'333;
  for (int i = 0; i < n; ++i) {
    cv::Mat m(24, 32, type);
    const double scale = CV_MAT_DEPTH(type) == CV_16U ? 257.0 : 1.0;
    for (int y = 0; y < m.rows; ++y) {
      for (int x = 0; x < m.cols; ++x) {
        for (int c = 0; c < m.channels(); ++c) {
          const double v = (10 * i + x + y + 40 * c) * scale;
          if (CV_MAT_DEPTH(type) == CV_16U) {
            m.ptr<uint16_t>(y)[x * m.channels() + c] = uint16_t(v);
          } else {
            m.ptr<uint8_t>(y)[x * m.channels() + c] = uint8_t(v);
          }
        }
      }
    }
    write_png(d / "frames" / frame_name(i), m);
    fr << i << "," << t0 + i * period << "\n";
  }
  std::ofstream fo(d / "forces.csv");
  fo << "t_ns,fx,fy,fz,tx,ty,tz\n";
  for (int64_t t = t0 - 20'000'000; t <= t0 + n * period + 20'000'000; t += 2'000'000) {
    fo << t << ",0.1,-0.2," << double(t - t0) * 1e-9 << ",0.001,0.002,0.003\n";
  }
  std::ofstream(d / "meta.json") << R"({"subject": "T01", "finger": "index"})";
}

// The message of the nf::Error that f throws, or "" when it throws none.
inline std::string error_of(const std::function<void()>& f) {
  try {
    f();
  } catch (const Error& e) {
    return e.what();
  }
  return "";
}

inline void write_file(const fs::path& p, const std::string& text) { std::ofstream(p) << text; }

}  // namespace nf::session::testing
