#pragma once
// The HDF5 session file's schema, defined once (docs/session-format.md, docs/daemon.md
// "Recorded datasets"): the format string and version, the root and group attributes, and
// every dataset with its element type, row shape and which row count it follows. The batch
// writer (session_h5.cpp), the recorder's streaming writer (stream_writer.cpp), the reader
// and the recording check (session_file.cpp) all take their names and shapes from here.
#include <cstddef>
#include <cstdint>

namespace nf::session::format {

inline constexpr const char* kFormat = "nailforce-session";
inline constexpr int64_t kVersion = 1;
inline constexpr const char* kForceFrame =
    "docs/force-frame.md: +fx lateral toward image right, +fy toward the fingertip, +fz normal pressing (fz >= 0)";
inline constexpr const char* kClock = "CLOCK_MONOTONIC";
// Root attribute of recordings only (the bits of /predictions/flags).
inline constexpr const char* kRecorderFlags =
    "predictions/flags bits: 1 frame_ok, 2 covered, 4 model, 8 registered, 16 in_range, 32 residual_ok, 64 usable";

// /frames/images is chunked one frame per chunk; `nailforce import` compresses it this much.
inline constexpr int kImportDeflate = 3;
// /events/json rows: fixed-length, NUL-padded UTF-8 (SWMR cannot write variable-length
// strings); an event longer than kEventBytes - 1 bytes is cut there.
inline constexpr size_t kEventBytes = 1024;

// The optional labels of an import (variable-length strings, written by the batch writer).
inline constexpr const char* kLabels = "labels";
inline constexpr const char* kLabelFrame = "labels/frame";
inline constexpr const char* kLabelSubject = "labels/subject";
inline constexpr const char* kLabelDirection = "labels/direction";

// Which count a dataset's first dimension follows.
enum class Rows : uint8_t { frames, samples, events };
// Element type. pixel: uint8 or uint16 by /frames bit_depth; event: kEventBytes string.
enum class Elem : uint8_t { int64, float64, pixel, event };

struct Attr {
  const char* name = nullptr;
  const char* value = nullptr;
};

struct Dataset {
  const char* path;    // relative to the root, e.g. "frames/t_ns"
  Rows rows;
  Elem elem;
  size_t cols;         // elements per row: 1 is a 1-d dataset [n]; else [n, cols]. Images: [n, h, w, c]
  size_t chunk_rows;   // the streaming writer's chunk (images: 1 frame)
  bool base;           // in every session file, imports too; else written by the recorder only
  Attr attrs[2];       // string attributes of the dataset (null names: none)
};

// Index of each dataset in kDatasets.
enum Id : size_t {
  kImages, kFrameT, kFrameId, kForceT, kForceWrench, kPairWrench, kPairN, kPairCovered, kPredSeq, kPredPublish,
  kPredForce, kPredCov, kPredQuality, kPredFlags, kEventT, kEventJson, kDatasetCount
};

// In the order the streaming writer creates them (groups in the order they first appear).
inline constexpr Dataset kDatasets[kDatasetCount] = {
    {"frames/images", Rows::frames, Elem::pixel, 0, 1, true, {{"dims", "frame, row, column, channel"}, {}}},
    {"frames/t_ns", Rows::frames, Elem::int64, 1, 256, true,
     {{"units", "ns"}, {"meaning", "mid-exposure time, host CLOCK_MONOTONIC"}}},
    {"frames/frame_id", Rows::frames, Elem::int64, 1, 256, false, {}},
    {"forces/t_ns", Rows::samples, Elem::int64, 1, 4096, true, {}},
    {"forces/wrench", Rows::samples, Elem::float64, 6, 4096, true,
     {{"columns", "fx,fy,fz,tx,ty,tz"}, {"units", "N,N,N,N*m,N*m,N*m"}}},
    {"pairing/wrench", Rows::frames, Elem::float64, 6, 256, false, {}},
    {"pairing/n_samples", Rows::frames, Elem::int64, 1, 256, false, {}},
    {"pairing/covered", Rows::frames, Elem::int64, 1, 256, false, {}},
    {"predictions/seq", Rows::frames, Elem::int64, 1, 256, false, {}},
    {"predictions/publish_t_ns", Rows::frames, Elem::int64, 1, 256, false, {}},
    {"predictions/force", Rows::frames, Elem::float64, 3, 256, false, {}},
    {"predictions/cov", Rows::frames, Elem::float64, 9, 256, false, {}},
    {"predictions/quality", Rows::frames, Elem::float64, 1, 256, false, {}},
    {"predictions/flags", Rows::frames, Elem::int64, 1, 256, false, {}},
    {"events/t_ns", Rows::events, Elem::int64, 1, 64, false, {}},
    {"events/json", Rows::events, Elem::event, 1, 64, false, {}},
};

// The dataset that counts a group's rows: /frames/t_ns (written last of a frame's row, so a
// reader that sees the time sees the frame), /forces/t_ns, /events/t_ns (written first of
// theirs). A write failure cuts these back first.
constexpr Id index_of(Rows r) { return r == Rows::frames ? kFrameT : r == Rows::samples ? kForceT : kEventT; }

}  // namespace nf::session::format
