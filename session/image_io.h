#pragma once
// PNG frames in and out of the import format, in nailforce's channel order (R, G, B).
#include <filesystem>
#include <string>

#include <opencv2/core.hpp>

namespace nf::session {

// Decodes a PNG (8- or 16-bit; gray, RGB or RGBA — alpha is dropped) to gray or RGB.
// Throws nf::Error naming the file when it is missing or cannot be decoded.
cv::Mat read_png(const std::filesystem::path& file);

// Writes gray or RGB (8- or 16-bit) as PNG. compression 0..9.
void write_png(const std::filesystem::path& file, const cv::Mat& image, int compression = 3);

// "8-bit RGB" for an OpenCV type.
std::string describe_format(int cv_type);
// "320x240 8-bit RGB"
std::string describe(const cv::Mat& image);

}  // namespace nf::session
