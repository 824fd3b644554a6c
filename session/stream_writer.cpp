#include "session/stream_writer.h"

#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>

#include "session/events.h"
#include "session/session_file.h"

namespace nf::session {

namespace {

using format::kDatasets;

// Creates PATH, which must not exist, for H5Fcreate to take over: the system's own
// reason (exists, permission, read-only file system, no space) names the failure.
void create_exclusive(const std::filesystem::path& path) {
  const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0644);
  if (fd >= 0) {
    ::close(fd);
    return;
  }
  const int e = errno;
  if (e == EEXIST)
    throw FileExists(path.string() + " already exists: a recording never overwrites a file (choose another name)");
  throw Error(path.string() + ": cannot create: " + std::strerror(e));
}

std::string group_of(const char* path) { return std::string(path, std::strchr(path, '/')); }

int image_bits(const cv::Mat& m) { return m.depth() == CV_16U ? 16 : 8; }

// libhdf5's error stack printing is per thread (thread-safe builds): off on the writer's
// thread too, our messages replace it.
void quiet_hdf5() { H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr); }

}  // namespace

StreamWriter::~StreamWriter() = default;

std::unique_ptr<StreamWriter> StreamWriter::create(const std::filesystem::path& path, const nlohmann::json& meta,
                                                   const cv::Mat& first, int deflate) {
  quiet_hdf5();
  create_exclusive(path);
  std::unique_ptr<StreamWriter> w(new StreamWriter);
  try {
    w->f_ = h5::File::create(path);  // the file just made: ours to truncate
    h5::File& f = w->f_;
    write_root_attrs(f, "nailforced", meta);
    h5::set_attr(f, "recorder_flags", std::string(format::kRecorderFlags));
    const int bits = image_bits(first);
    w->image_type_ = native_type(format::Elem::pixel, bits);
    w->event_type_ = event_json_type();
    w->rows_img_ = first.rows, w->cols_img_ = first.cols, w->channels_img_ = first.channels();
    const hsize_t H = hsize_t(first.rows), W = hsize_t(first.cols), C = hsize_t(first.channels());
    std::string group;
    h5::Handle g;
    for (size_t i = 0; i < format::kDatasetCount; ++i) {
      const format::Dataset& d = kDatasets[i];
      if (group_of(d.path) != group) {
        group = group_of(d.path);
        g = h5::create_group(f, group);
        if (group == "frames") write_frames_attrs(g, first.cols, first.rows, first.channels(), bits);
      }
      const std::string name = std::strchr(d.path, '/') + 1;
      if (d.elem == format::Elem::pixel) {
        w->ds_[i] = h5::create_chunked(g, name, w->image_type_, {0, H, W, C}, {d.chunk_rows, H, W, C}, deflate);
      } else {
        const hid_t type = d.elem == format::Elem::event ? w->event_type_.id() : native_type(d.elem);
        w->ds_[i] = d.cols == 1 ? h5::create_chunked(g, name, type, {0}, {d.chunk_rows}, 0)
                                : h5::create_chunked(g, name, type, {0, d.cols}, {d.chunk_rows, d.cols}, 0);
      }
      write_dataset_attrs(w->ds_[i], format::Id(i));
    }
    if (H5Fstart_swmr_write(f) < 0) throw Error(path.string() + ": cannot switch to SWMR writing");
  } catch (...) {
    w.reset();
    std::error_code ec;
    std::filesystem::remove(path, ec);
    throw;
  }
  return w;
}

std::unique_ptr<StreamWriter> StreamWriter::append(const std::filesystem::path& path, const cv::Mat& first) {
  quiet_hdf5();
  std::unique_ptr<StreamWriter> w(new StreamWriter);
  const std::string p = path.string();
  if (!std::filesystem::exists(path)) throw Error(p + ": no such session to append to");
  h5::Handle fapl(H5Pcreate(H5P_FILE_ACCESS), H5Pclose);
  H5Pset_libver_bounds(fapl, H5F_LIBVER_V110, H5F_LIBVER_LATEST);
  // A writer killed while recording leaves the superblock marked open for SWMR writing;
  // clear the mark as `h5clear -s` does (the file is consistent up to its last flush).
  hbool_t clear = 1;
  H5Pset(fapl, "clear_status_flags", &clear);
  const hid_t id = H5Fopen(p.c_str(), H5F_ACC_RDWR, fapl);
  if (id < 0) throw Error(p + ": cannot reopen the session for appending");
  w->f_ = h5::File{h5::Handle(id, H5Fclose), p};
  h5::File& f = w->f_;
  if (!h5::has_attr(f, "format") || h5::get_attr_string(f, "format") != format::kFormat)
    throw Error(p + ": not a nailforce session file");
  w->open_all();
  const auto d = h5::dims(w->ds_[format::kImages]);
  if (d.size() != 4 || d[1] != hsize_t(first.rows) || d[2] != hsize_t(first.cols) || d[3] != hsize_t(first.channels()))
    throw Error(p + ": its frames are not the camera's size and format now: cannot append");
  {
    h5::Handle t(H5Dget_type(w->ds_[format::kImages]), H5Tclose);
    w->image_type_ = H5Tget_size(t) == 2 ? H5T_NATIVE_UINT16 : H5T_NATIVE_UINT8;
    if ((first.depth() == CV_16U) != (H5Tget_size(t) == 2)) throw Error(p + ": bit depth differs: cannot append");
  }
  w->rows_img_ = first.rows, w->cols_img_ = first.cols, w->channels_img_ = first.channels();
  w->event_type_ = event_json_type();
  // A crash or a full disk can leave datasets of one count at different lengths: continue
  // after the rows every one of them has (the reader reads those, session_h5.cpp),
  // cutting the longer ones back so that the new rows line up.
  RowCounts n{UINT64_MAX, UINT64_MAX, UINT64_MAX};
  for (size_t i = 0; i < format::kDatasetCount; ++i) {
    const uint64_t r = h5::dims(w->ds_[i])[0];
    uint64_t& c = kDatasets[i].rows == format::Rows::frames    ? n.frames
                  : kDatasets[i].rows == format::Rows::samples ? n.samples
                                                               : n.events;
    c = std::min(c, r);
  }
  w->rows_ = w->durable_ = n;
  if (n.samples > 0)
    h5::read_rows(w->ds_[format::kForceT], H5T_NATIVE_INT64, n.samples - 1, 1, &w->last_force_t_ns_);
  w->durable_last_force_t_ns_ = w->last_force_t_ns_;
  if (const std::string why = w->cut_back_to_durable(); !why.empty()) throw Error(p + ": " + why);
  if (H5Fstart_swmr_write(f) < 0) throw Error(p + ": cannot switch to SWMR writing");
  return w;
}

void StreamWriter::open_all() {
  for (size_t i = 0; i < format::kDatasetCount; ++i) ds_[i] = h5::open_dataset(f_, kDatasets[i].path);
}

void StreamWriter::append_forces(const std::vector<ForceSample>& samples) {
  if (samples.empty()) return;
  std::vector<int64_t> t(samples.size());
  std::vector<double> w(samples.size() * 6);
  int64_t prev = last_force_t_ns_;
  for (size_t i = 0; i < samples.size(); ++i) {
    if (samples[i].t_ns <= prev)
      throw Error(f_.path + ": force sample at " + std::to_string(samples[i].t_ns) + " ns is not after the previous " +
                  std::to_string(prev) + " ns (/forces/t_ns is strictly increasing)");
    prev = t[i] = samples[i].t_ns;
    std::copy(samples[i].w.begin(), samples[i].w.end(), w.begin() + std::ptrdiff_t(6 * i));
  }
  const hsize_t n = samples.size();
  h5::write_rows(ds_[format::kForceT], H5T_NATIVE_INT64, rows_.samples, n, t.data());
  h5::write_rows(ds_[format::kForceWrench], H5T_NATIVE_DOUBLE, rows_.samples, n, w.data());
  rows_.samples += n;
  last_force_t_ns_ = prev;
}

void StreamWriter::append_frame(const FrameRow& r, cv::Mat& image) {
  if (image.rows != rows_img_ || image.cols != cols_img_ || image.channels() != channels_img_ ||
      (image.depth() == CV_16U) != (image_type_ == H5T_NATIVE_UINT16) ||
      (image.depth() != CV_16U && image.depth() != CV_8U))
    throw Error(f_.path + ": a frame of " + std::to_string(image.cols) + "x" + std::to_string(image.rows) + "x" +
                std::to_string(image.channels()) + ", expected the recording's " + std::to_string(cols_img_) + "x" +
                std::to_string(rows_img_) + "x" + std::to_string(channels_img_));
  if (!image.isContinuous()) image = image.clone();
  const hsize_t i = rows_.frames;
  using namespace format;
  h5::write_rows(ds_[kImages], image_type_, i, 1, image.data);
  const int64_t cov = r.covered ? 1 : 0;
  h5::write_rows(ds_[kFrameId], H5T_NATIVE_INT64, i, 1, &r.frame_id);
  h5::write_rows(ds_[kPairWrench], H5T_NATIVE_DOUBLE, i, 1, r.pair_wrench.data());
  h5::write_rows(ds_[kPairN], H5T_NATIVE_INT64, i, 1, &r.pair_n);
  h5::write_rows(ds_[kPairCovered], H5T_NATIVE_INT64, i, 1, &cov);
  h5::write_rows(ds_[kPredSeq], H5T_NATIVE_INT64, i, 1, &r.seq);
  h5::write_rows(ds_[kPredPublish], H5T_NATIVE_INT64, i, 1, &r.publish_t_ns);
  h5::write_rows(ds_[kPredForce], H5T_NATIVE_DOUBLE, i, 1, r.force.data());
  h5::write_rows(ds_[kPredCov], H5T_NATIVE_DOUBLE, i, 1, r.cov.data());
  h5::write_rows(ds_[kPredQuality], H5T_NATIVE_DOUBLE, i, 1, &r.quality);
  h5::write_rows(ds_[kPredFlags], H5T_NATIVE_INT64, i, 1, &r.flags);
  // t_ns last: a reader that sees the time sees the frame.
  h5::write_rows(ds_[kFrameT], H5T_NATIVE_INT64, i, 1, &r.t_ns);
  ++rows_.frames;
}

void StreamWriter::append_event(int64_t t_ns, std::string_view json) {
  write_event_row(ds_[format::kEventT], ds_[format::kEventJson], event_type_, rows_.events, t_ns, json);
  ++rows_.events;
}

void StreamWriter::flush() {
  if (H5Fflush(f_, H5F_SCOPE_GLOBAL) < 0) throw Error(f_.path + ": flush failed (disk full?)");
  // H5Fflush hands the data to the kernel; fsync makes it survive a power loss too.
  void* handle = nullptr;
  if (H5Fget_vfd_handle(f_, H5P_DEFAULT, &handle) >= 0 && handle != nullptr && fsync(*static_cast<int*>(handle)) != 0)
    throw Error(f_.path + ": fsync failed: " + std::strerror(errno));
  durable_ = rows_;
  durable_last_force_t_ns_ = last_force_t_ns_;
}

std::string StreamWriter::cut_back_to_durable() noexcept {
  std::string why;
  auto cut = [&](size_t i) {
    const hid_t ds = ds_[i].id();
    if (ds < 0) return;
    const format::Rows c = kDatasets[i].rows;
    const uint64_t rows = c == format::Rows::frames    ? durable_.frames
                          : c == format::Rows::samples ? durable_.samples
                                                       : durable_.events;
    h5::Handle space(H5Dget_space(ds), H5Sclose);
    std::vector<hsize_t> d(size_t(std::max(0, H5Sget_simple_extent_ndims(space))));
    if (d.empty() || H5Sget_simple_extent_dims(space, d.data(), nullptr) < 0 || d[0] <= rows) return;
    d[0] = rows;
    if (H5Dset_extent(ds, d.data()) < 0 && why.empty()) why = "cannot cut " + h5::where(ds) + " back";
  };
  // The index datasets first: should a later cut fail, what a reader sees as frames,
  // samples and events is already what the disk holds.
  for (const format::Rows c : {format::Rows::frames, format::Rows::samples, format::Rows::events}) {
    cut(format::index_of(c));
    for (size_t i = 0; i < format::kDatasetCount; ++i)
      if (kDatasets[i].rows == c && i != size_t(format::index_of(c))) cut(i);
  }
  if (rows_.samples > durable_.samples) last_force_t_ns_ = durable_last_force_t_ns_;
  rows_.frames = std::min(rows_.frames, durable_.frames);
  rows_.samples = std::min(rows_.samples, durable_.samples);
  rows_.events = std::min(rows_.events, durable_.events);
  if (H5Fflush(f_, H5F_SCOPE_GLOBAL) < 0 && why.empty()) why = "cannot flush after cutting back";
  return why;
}

}  // namespace nf::session
