#pragma once
// A recorded session: frames with mid-exposure times, force samples, labels, metadata.
// Two on-disk forms, one in-memory view (docs/session-format.md):
//   - an import directory (frames/NNNNNN.png, frames.csv, forces.csv, meta.json, labels.csv)
//   - an HDF5 session file (*.h5)
// open_session() takes either. Metadata, times and forces are read eagerly and fully
// validated; frames are read one at a time on demand, so a session of any length fits
// in memory.
#include <cstdint>
#include <filesystem>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>

#include "common/force.h"

namespace nf::session {

// The six force directions of 000 (direction classifier), as written in labels.csv.
inline constexpr const char* kDirections[6] = {"+fx", "-fx", "+fy", "-fy", "-fz", "zero"};

struct Label {
  int64_t frame{};
  std::string subject;
  std::string direction;  // one of kDirections
};

// Frames on demand. Images are RGB (channel order R, G, B) or single-channel gray,
// 8- or 16-bit (CV_8UC3, CV_8UC1, CV_16UC3, CV_16UC1).
class FrameStore {
 public:
  virtual ~FrameStore() = default;
  virtual size_t size() const = 0;
  // Throws nf::Error naming the file (and frame) when a frame cannot be read or
  // does not match the session's size and format.
  virtual cv::Mat read(size_t index) const = 0;
};

struct Session {
  std::filesystem::path source;       // where it was read from
  nlohmann::json meta = nlohmann::json::object();  // free-form (subject, finger, camera)
  int width{}, height{}, channels{};  // of every frame
  int depth_bits{};                   // 8 or 16
  std::vector<int64_t> frame_t_ns;    // mid-exposure time of each frame. Unit: [ns]
  std::vector<ForceSample> forces;    // strictly increasing t_ns
  std::vector<Label> labels;          // empty when the session has none
  std::shared_ptr<const FrameStore> frames;
  // What the reader worked around, one sentence each naming the file (e.g. a recording cut
  // off by a full disk: only the frames every dataset has are read). Also printed to
  // stderr as "warning: ..." when read.
  std::vector<std::string> warnings;

  size_t frame_count() const { return frame_t_ns.size(); }
  std::string subject() const;  // meta["subject"] as a string, or "" when absent
};

using Progress = std::function<void(size_t done, size_t total)>;

// Opens an import directory or an HDF5 session file. Throws nf::Error naming the
// file, line and value of the first problem found.
Session open_session(const std::filesystem::path& path);

// Forces beyond a sensor's physical range are refused on reading an import directory (a
// unit or parsing error upstream): |fx|, |fy|, |fz| at most this, in newtons by default.
inline constexpr double kDefaultMaxForceN = 1000.0;

// Reads an import directory (the plain format other labs write). Forces with a magnitude
// above `max_force_n` are refused, naming the file, line and column.
Session read_import_dir(const std::filesystem::path& dir, double max_force_n = kDefaultMaxForceN);

// Reads an HDF5 session file written by write_session_h5 or by the daemon's recorder.
Session read_session_h5(const std::filesystem::path& file);

// Writes an HDF5 session file. Reads every frame (so a bad PNG fails the import),
// writes to "<file>.tmp-<pid>" and renames into place only when complete.
void write_session_h5(const Session& s, const std::filesystem::path& file,
                      const Progress& progress = {});

}  // namespace nf::session
