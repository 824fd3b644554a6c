#include "session/image_io.h"

#include <algorithm>
#include <cerrno>
#include <cstdio>
#include <cstring>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "common/error.h"
#include "common/output_files.h"

namespace nf::session {

namespace {

// What a file's first bytes say it is, for a file that is not a PNG; "" when unknown.
std::string image_kind(const unsigned char* b, size_t n) {
  auto starts = [&](const char* sig, size_t len, size_t at = 0) {
    return n >= at + len && std::memcmp(b + at, sig, len) == 0;
  };
  if (starts("\xFF\xD8\xFF", 3)) return "a JPEG image";
  if (starts("GIF87a", 6) || starts("GIF89a", 6)) return "a GIF image";
  if (starts("BM", 2)) return "a BMP image";
  if (starts("II*\0", 4) || starts("MM\0*", 4)) return "a TIFF image";
  if (starts("RIFF", 4) && starts("WEBP", 4, 8)) return "a WebP image";
  if (starts("\0\0\0\x0CjP  ", 8) || starts("\xFF\x4F\xFF\x51", 4)) return "a JPEG 2000 image";
  if (starts("ftyp", 4, 4)) return "an ISO media file (HEIF/AVIF?)";
  return "";
}

// Frames must be lossless: the file's signature, not its name, decides. Throws nf::Error
// naming the file and what it is instead.
void require_png_signature(const std::filesystem::path& file) {
  unsigned char b[16] = {};
  size_t n = 0;
  if (FILE* f = std::fopen(file.c_str(), "rb")) {
    n = std::fread(b, 1, sizeof b, f);
    std::fclose(f);
  } else {
    throw Error(file.string() + ": cannot be opened (" + std::strerror(errno) + ")");
  }
  static const unsigned char png[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
  if (n >= 8 && std::memcmp(b, png, 8) == 0) return;
  if (n == 0) throw Error(file.string() + ": cannot be decoded: the file is empty (expected a PNG frame)");
  const std::string kind = image_kind(b, n);
  if (!kind.empty()) {
    throw Error(file.string() + ": is " + kind + ", not a PNG: frames must be lossless PNG (lossy compression "
                "changes the pixel values a model is fitted on); export the camera's original frames as PNG");
  }
  char hex[64] = {0};
  for (size_t i = 0, at = 0; i < std::min<size_t>(n, 8); ++i) at += size_t(std::snprintf(hex + at, sizeof hex - at, "%s%02x", i ? " " : "", b[i]));
  throw Error(file.string() + ": cannot be decoded: not a PNG file (it starts with bytes " + hex +
              "; a PNG starts with 89 50 4e 47 0d 0a 1a 0a)");
}

}  // namespace

cv::Mat read_png(const std::filesystem::path& file) {
  if (!std::filesystem::exists(file)) throw Error(file.string() + ": missing frame file");
  require_png_signature(file);
  cv::Mat raw = cv::imread(file.string(), cv::IMREAD_UNCHANGED);
  if (raw.empty()) throw Error(file.string() + ": cannot be decoded as an image (not a PNG?)");
  if (raw.depth() != CV_8U && raw.depth() != CV_16U) {
    throw Error(file.string() + ": " + describe(raw) + "; expected 8- or 16-bit");
  }
  cv::Mat out;
  switch (raw.channels()) {
    case 1: out = raw; break;
    case 3: cv::cvtColor(raw, out, cv::COLOR_BGR2RGB); break;
    case 4: cv::cvtColor(raw, out, cv::COLOR_BGRA2RGB); break;
    default:
      throw Error(file.string() + ": " + std::to_string(raw.channels()) +
                  " channels; expected gray, RGB or RGBA");
  }
  return out;
}

void write_png(const std::filesystem::path& file, const cv::Mat& image, int compression) {
  cv::Mat bgr;
  if (image.channels() == 3) {
    cv::cvtColor(image, bgr, cv::COLOR_RGB2BGR);
  } else {
    bgr = image;
  }
  std::vector<uchar> png;
  if (!cv::imencode(".png", bgr, png, {cv::IMWRITE_PNG_COMPRESSION, compression})) {
    throw Error(file.string() + ": cannot encode PNG");
  }
  out::write_text_file(file, std::string(png.begin(), png.end()));  // every write checked (a full disk)
}

std::string describe_format(int cv_type) {
  const int ch = CV_MAT_CN(cv_type), depth = CV_MAT_DEPTH(cv_type);
  const std::string kind = ch == 1 ? "gray" : ch == 3 ? "RGB" : std::to_string(ch) + "-channel";
  const int bits = depth == CV_8U ? 8 : depth == CV_16U ? 16 : 0;
  return (bits ? std::to_string(bits) + "-bit " : std::string("non-integer ")) + kind;
}

std::string describe(const cv::Mat& image) {
  return std::to_string(image.cols) + "x" + std::to_string(image.rows) + " " + describe_format(image.type());
}

}  // namespace nf::session
