#pragma once
// Opening, checking and describing HDF5 session files, shared by the batch writer
// (session_h5.cpp), the streaming writer (stream_writer.cpp) and the readers: the schema
// itself is session/format.h.
#include <cstdint>
#include <filesystem>
#include <string>

#include <nlohmann/json.hpp>

#include "common/h5.h"
#include "session/format.h"

namespace nf::session {

// Read-only; also a file still open for writing, or left so by a writer that was killed
// (its superblock then says "open for SWMR writing": opened for SWMR reading). Throws
// nf::Error naming PATH when it is missing, not HDF5, or cannot be opened.
h5::File open_session_file(const std::filesystem::path& path);

// Throws nf::Error naming the file unless its `format` and `format_version` attributes
// are ours (format.h).
void check_format(const h5::File& f);

// Throws nf::Error naming the file and the dataset unless every dataset of
// format::kDatasets is there with its rank and row width: what the streaming writer's
// append opens (`nailforced --probe calibration-session`). Opens PATH as above.
void check_recording(const std::filesystem::path& path);

// The writers' shared attributes, in this order: the root's (format, version, software
// version, created_utc, source, meta_json, force_frame, clock), /frames' (width, height,
// channels, bit_depth, channel_order) and a dataset's own (format::Dataset::attrs).
void write_root_attrs(hid_t file, const std::string& source, const nlohmann::json& meta);
void write_frames_attrs(hid_t frames, int width, int height, int channels, int bits);
void write_dataset_attrs(hid_t dataset, format::Id id);

// The memory type of a dataset's elements (pixels: by bit depth).
hid_t native_type(format::Elem e, int bits = 8);

}  // namespace nf::session
