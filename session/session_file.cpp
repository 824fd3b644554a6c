#include "session/session_file.h"

#include "common/error.h"
#include "common/time.h"
#include "nailforce/version.h"

namespace nf::session {

h5::File open_session_file(const std::filesystem::path& path) {
  try {
    return h5::File::open_read(path);  // names a missing file and one that is not HDF5
  } catch (const Error&) {
    // A file open for SWMR writing (or left so by a killed writer) opens only for SWMR
    // reading; anything else fails this too and keeps the first error.
    const hid_t id = H5Fopen(path.c_str(), H5F_ACC_RDONLY | H5F_ACC_SWMR_READ, H5P_DEFAULT);
    if (id < 0) throw;
    return h5::File{h5::Handle(id, H5Fclose), path.string()};
  }
}

void check_format(const h5::File& f) {
  if (!h5::has_attr(f, "format") || h5::get_attr_string(f, "format") != format::kFormat)
    throw Error(f.path + ": not a nailforce session file (attribute 'format' is not '" + format::kFormat + "')");
  const int64_t version = h5::get_attr_int(f, "format_version");
  if (version != format::kVersion)
    throw Error(f.path + ": session format_version " + std::to_string(version) + "; this build reads " +
                std::to_string(format::kVersion));
}

void check_recording(const std::filesystem::path& path) {
  const h5::File f = open_session_file(path);
  check_format(f);
  for (const format::Dataset& d : format::kDatasets) {
    if (!h5::exists(f, d.path))
      throw Error(f.path + ": /" + d.path + " is missing (expected in a recording, docs/daemon.md)");
    const auto dims = h5::dims(h5::open_dataset(f, d.path));
    const bool ok = d.elem == format::Elem::pixel ? dims.size() == 4
                    : d.cols == 1                 ? dims.size() == 1
                                                  : dims.size() == 2 && dims[1] == d.cols;
    if (!ok) {
      std::string shape;
      for (const hsize_t n : dims) shape += (shape.empty() ? "" : ", ") + std::to_string(n);
      throw Error(f.path + ": /" + d.path + " has shape [" + shape + "], expected " +
                  (d.elem == format::Elem::pixel ? std::string("[N, height, width, channels]")
                   : d.cols == 1                 ? std::string("[N]")
                                                 : "[N, " + std::to_string(d.cols) + "]"));
    }
  }
}

void write_root_attrs(hid_t file, const std::string& source, const nlohmann::json& meta) {
  h5::set_attr(file, "format", std::string(format::kFormat));
  h5::set_attr(file, "format_version", format::kVersion);
  h5::set_attr(file, "software_version", std::string(NF_VERSION));
  h5::set_attr(file, "created_utc", utc_timestamp());
  h5::set_attr(file, "source", source);
  h5::set_attr(file, "meta_json", meta.dump());
  h5::set_attr(file, "force_frame", std::string(format::kForceFrame));
  h5::set_attr(file, "clock", std::string(format::kClock));
}

void write_frames_attrs(hid_t frames, int width, int height, int channels, int bits) {
  h5::set_attr(frames, "width", int64_t{width});
  h5::set_attr(frames, "height", int64_t{height});
  h5::set_attr(frames, "channels", int64_t{channels});
  h5::set_attr(frames, "bit_depth", int64_t{bits});
  h5::set_attr(frames, "channel_order", std::string(channels == 3 ? "RGB" : "gray"));
}

void write_dataset_attrs(hid_t dataset, format::Id id) {
  for (const format::Attr& a : format::kDatasets[id].attrs)
    if (a.name) h5::set_attr(dataset, a.name, std::string(a.value));
}

hid_t native_type(format::Elem e, int bits) {
  switch (e) {
    case format::Elem::int64: return H5T_NATIVE_INT64;
    case format::Elem::float64: return H5T_NATIVE_DOUBLE;
    case format::Elem::pixel: return bits == 16 ? H5T_NATIVE_UINT16 : H5T_NATIVE_UINT8;
    case format::Elem::event: break;
  }
  throw Error("session: event strings have no native type (events.h: event_json_type)");
}

}  // namespace nf::session
