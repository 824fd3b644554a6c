#include "session/image_io.h"

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "common/error.h"

namespace nf::session {

cv::Mat read_png(const std::filesystem::path& file) {
  if (!std::filesystem::exists(file)) throw Error(file.string() + ": missing frame file");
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
  if (!cv::imwrite(file.string(), bgr, {cv::IMWRITE_PNG_COMPRESSION, compression})) {
    throw Error(file.string() + ": cannot write PNG");
  }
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
