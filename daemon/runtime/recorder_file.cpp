#include "daemon/runtime/recorder_file.h"

#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <utility>

#include "estimator/model_file.h"
#include "nailforce/version.h"

namespace nf::rt {

namespace {

constexpr size_t kEventBytes = 1024;  // fixed-length event strings (SWMR has no VL writes)

h5::Handle event_type() {
  h5::Handle t(H5Tcopy(H5T_C_S1), H5Tclose);
  H5Tset_size(t, kEventBytes);
  H5Tset_strpad(t, H5T_STR_NULLPAD);
  H5Tset_cset(t, H5T_CSET_UTF8);
  return t;
}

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

void fill_schema(RecorderFile& file, const nlohmann::json& meta, const cv::Mat& first, int deflate) {
  h5::File& f = file.f;
  h5::set_attr(f, "format", std::string("nailforce-session"));
  h5::set_attr(f, "format_version", int64_t{1});
  h5::set_attr(f, "software_version", std::string(NF_VERSION));
  h5::set_attr(f, "created_utc", utc_timestamp());
  h5::set_attr(f, "source", std::string("nailforced"));
  h5::set_attr(f, "meta_json", meta.dump());
  h5::set_attr(f, "force_frame",
               std::string("docs/force-frame.md: +fx lateral toward image right, +fy toward "
                           "the fingertip, +fz normal pressing (fz >= 0)"));
  h5::set_attr(f, "clock", std::string("CLOCK_MONOTONIC"));
  h5::set_attr(f, "recorder_flags",
               std::string("predictions/flags bits: 1 frame_ok, 2 covered, 4 model, 8 registered, "
                           "16 in_range, 32 residual_ok, 64 usable"));

  const int ch = first.channels();
  const int bits = first.depth() == CV_16U ? 16 : 8;
  file.image_type = bits == 16 ? H5T_NATIVE_UINT16 : H5T_NATIVE_UINT8;
  h5::Handle frames = h5::create_group(f, "frames");
  h5::set_attr(frames, "width", int64_t{first.cols});
  h5::set_attr(frames, "height", int64_t{first.rows});
  h5::set_attr(frames, "channels", int64_t{ch});
  h5::set_attr(frames, "bit_depth", int64_t{bits});
  h5::set_attr(frames, "channel_order", std::string(ch == 3 ? "RGB" : "gray"));
  const hsize_t H = hsize_t(first.rows), W = hsize_t(first.cols), C = hsize_t(ch);
  file.images = h5::create_chunked(frames, "images", file.image_type, {0, H, W, C}, {1, H, W, C}, deflate);
  h5::set_attr(file.images, "dims", std::string("frame, row, column, channel"));
  file.frame_t = h5::create_chunked(frames, "t_ns", H5T_NATIVE_INT64, {0}, {256}, 0);
  h5::set_attr(file.frame_t, "units", std::string("ns"));
  h5::set_attr(file.frame_t, "meaning", std::string("mid-exposure time, host CLOCK_MONOTONIC"));
  file.frame_id = h5::create_chunked(frames, "frame_id", H5T_NATIVE_INT64, {0}, {256}, 0);

  h5::Handle forces = h5::create_group(f, "forces");
  file.forces_t = h5::create_chunked(forces, "t_ns", H5T_NATIVE_INT64, {0}, {4096}, 0);
  file.wrench = h5::create_chunked(forces, "wrench", H5T_NATIVE_DOUBLE, {0, 6}, {4096, 6}, 0);
  h5::set_attr(file.wrench, "columns", std::string("fx,fy,fz,tx,ty,tz"));
  h5::set_attr(file.wrench, "units", std::string("N,N,N,N*m,N*m,N*m"));

  h5::Handle pairing = h5::create_group(f, "pairing");
  file.pair_w = h5::create_chunked(pairing, "wrench", H5T_NATIVE_DOUBLE, {0, 6}, {256, 6}, 0);
  file.pair_n = h5::create_chunked(pairing, "n_samples", H5T_NATIVE_INT64, {0}, {256}, 0);
  file.pair_cov = h5::create_chunked(pairing, "covered", H5T_NATIVE_INT64, {0}, {256}, 0);

  h5::Handle pred = h5::create_group(f, "predictions");
  file.pred_seq = h5::create_chunked(pred, "seq", H5T_NATIVE_INT64, {0}, {256}, 0);
  file.pred_pub = h5::create_chunked(pred, "publish_t_ns", H5T_NATIVE_INT64, {0}, {256}, 0);
  file.pred_f = h5::create_chunked(pred, "force", H5T_NATIVE_DOUBLE, {0, 3}, {256, 3}, 0);
  file.pred_cov = h5::create_chunked(pred, "cov", H5T_NATIVE_DOUBLE, {0, 9}, {256, 9}, 0);
  file.pred_q = h5::create_chunked(pred, "quality", H5T_NATIVE_DOUBLE, {0}, {256}, 0);
  file.pred_flags = h5::create_chunked(pred, "flags", H5T_NATIVE_INT64, {0}, {256}, 0);

  h5::Handle ev = h5::create_group(f, "events");
  file.ev_t = h5::create_chunked(ev, "t_ns", H5T_NATIVE_INT64, {0}, {64}, 0);
  file.ev_type = event_type();
  file.ev_json = h5::create_chunked(ev, "json", file.ev_type, {0}, {64}, 0);
}

}  // namespace

std::unique_ptr<RecorderFile> RecorderFile::create(const std::filesystem::path& path, const nlohmann::json& meta,
                                                   const cv::Mat& first, int deflate) {
  create_exclusive(path);
  auto file = std::make_unique<RecorderFile>();
  try {
    file->f = h5::File::create(path);  // the file just made: ours to truncate
    fill_schema(*file, meta, first, deflate);
    if (H5Fstart_swmr_write(file->f) < 0) throw Error(path.string() + ": cannot switch to SWMR writing");
  } catch (...) {
    file.reset();
    std::error_code ec;
    std::filesystem::remove(path, ec);
    throw;
  }
  return file;
}

std::unique_ptr<RecorderFile> RecorderFile::append(const std::filesystem::path& path, const cv::Mat& first) {
  auto file = std::make_unique<RecorderFile>();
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
  file->f = h5::File{h5::Handle(id, H5Fclose), p};
  h5::File& f = file->f;
  if (!h5::has_attr(f, "format") || h5::get_attr_string(f, "format") != "nailforce-session")
    throw Error(p + ": not a nailforce session file");
  file->images = h5::open_dataset(f, "frames/images");
  const auto d = h5::dims(file->images);
  if (d.size() != 4 || d[1] != hsize_t(first.rows) || d[2] != hsize_t(first.cols) || d[3] != hsize_t(first.channels()))
    throw Error(p + ": its frames are not the camera's size and format now: cannot append");
  {
    h5::Handle t(H5Dget_type(file->images), H5Tclose);
    file->image_type = H5Tget_size(t) == 2 ? H5T_NATIVE_UINT16 : H5T_NATIVE_UINT8;
    if ((first.depth() == CV_16U) != (H5Tget_size(t) == 2)) throw Error(p + ": bit depth differs: cannot append");
  }
  file->frame_t = h5::open_dataset(f, "frames/t_ns");
  file->frame_id = h5::open_dataset(f, "frames/frame_id");
  file->forces_t = h5::open_dataset(f, "forces/t_ns");
  file->wrench = h5::open_dataset(f, "forces/wrench");
  file->pair_w = h5::open_dataset(f, "pairing/wrench");
  file->pair_n = h5::open_dataset(f, "pairing/n_samples");
  file->pair_cov = h5::open_dataset(f, "pairing/covered");
  file->pred_seq = h5::open_dataset(f, "predictions/seq");
  file->pred_pub = h5::open_dataset(f, "predictions/publish_t_ns");
  file->pred_f = h5::open_dataset(f, "predictions/force");
  file->pred_cov = h5::open_dataset(f, "predictions/cov");
  file->pred_q = h5::open_dataset(f, "predictions/quality");
  file->pred_flags = h5::open_dataset(f, "predictions/flags");
  file->ev_t = h5::open_dataset(f, "events/t_ns");
  file->ev_json = h5::open_dataset(f, "events/json");
  file->ev_type = event_type();
  // A crash or a full disk can leave datasets of one group at different lengths: continue
  // after the rows every dataset of the group has (the reader reads those, session_h5.cpp),
  // cutting the longer ones back so that the new rows line up.
  hsize_t nf = h5::dims(file->frame_t)[0];
  for (hid_t ds : {file->images.id(), file->frame_id.id(), file->pair_w.id(), file->pair_n.id(), file->pair_cov.id(),
                   file->pred_seq.id(), file->pred_pub.id(), file->pred_f.id(), file->pred_cov.id(),
                   file->pred_q.id(), file->pred_flags.id()})
    nf = std::min(nf, h5::dims(ds)[0]);
  file->n_frames = file->durable_frames = nf;
  file->n_samples = file->durable_samples = std::min(h5::dims(file->forces_t)[0], h5::dims(file->wrench)[0]);
  file->n_events = file->durable_events = std::min(h5::dims(file->ev_t)[0], h5::dims(file->ev_json)[0]);
  if (file->n_samples > 0) h5::read_rows(file->forces_t, H5T_NATIVE_INT64, file->n_samples - 1, 1, &file->last_t_ns);
  if (const std::string why = file->cut_back_to_durable(); !why.empty()) throw Error(p + ": " + why);
  if (H5Fstart_swmr_write(f) < 0) throw Error(p + ": cannot switch to SWMR writing");
  return file;
}

void RecorderFile::add_sample(const ForceSample& s) {
  if (s.t_ns <= last_t_ns) return;  // /forces/t_ns is strictly increasing
  if (!forces_started) {
    if (s.t_ns < first_lo_ns) {
      bracket = s;  // the newest sample before the window: pairing's coverage looks at it
      return;
    }
    forces_started = true;
    if (bracket) add_sample(*std::exchange(bracket, std::nullopt));
  }
  last_t_ns = s.t_ns;
  t_buf.push_back(s.t_ns);
  w_buf.insert(w_buf.end(), s.w.begin(), s.w.end());
}

void RecorderFile::write_samples() {
  if (t_buf.empty()) return;
  const hsize_t n = t_buf.size();
  h5::write_rows(forces_t, H5T_NATIVE_INT64, n_samples, n, t_buf.data());
  h5::write_rows(wrench, H5T_NATIVE_DOUBLE, n_samples, n, w_buf.data());
  n_samples += n;
  t_buf.clear();
  w_buf.clear();
}

void RecorderFile::write_frame(const FrameResult& r, cv::Mat& image) {
  if (!image.isContinuous()) image = image.clone();
  const hsize_t i = n_frames;
  h5::write_rows(images, image_type, i, 1, image.data);
  const int64_t id = int64_t(r.frame_id), seq = int64_t(r.seq), pub = r.publish_t_ns, n = r.paired.n_samples,
                cov = r.paired.covered ? 1 : 0, flags = r.flags;
  h5::write_rows(frame_id, H5T_NATIVE_INT64, i, 1, &id);
  h5::write_rows(pair_w, H5T_NATIVE_DOUBLE, i, 1, r.paired.mean.w.data());
  h5::write_rows(pair_n, H5T_NATIVE_INT64, i, 1, &n);
  h5::write_rows(pair_cov, H5T_NATIVE_INT64, i, 1, &cov);
  h5::write_rows(pred_seq, H5T_NATIVE_INT64, i, 1, &seq);
  h5::write_rows(pred_pub, H5T_NATIVE_INT64, i, 1, &pub);
  h5::write_rows(pred_f, H5T_NATIVE_DOUBLE, i, 1, r.force.data());
  Eigen::Matrix<double, 3, 3, Eigen::RowMajor> c = r.cov;
  h5::write_rows(pred_cov, H5T_NATIVE_DOUBLE, i, 1, c.data());
  h5::write_rows(pred_q, H5T_NATIVE_DOUBLE, i, 1, &r.quality);
  h5::write_rows(pred_flags, H5T_NATIVE_INT64, i, 1, &flags);
  // t_ns last: a reader that sees the time sees the frame.
  h5::write_rows(frame_t, H5T_NATIVE_INT64, i, 1, &r.frame_t_ns);
  ++n_frames;
}

void RecorderFile::write_event(int64_t t_ns, const std::string& json) {
  char buf[kEventBytes] = {};
  std::memcpy(buf, json.data(), std::min(json.size(), kEventBytes - 1));
  h5::write_rows(ev_t, H5T_NATIVE_INT64, n_events, 1, &t_ns);
  h5::write_rows(ev_json, ev_type, n_events, 1, buf);
  ++n_events;
}

void RecorderFile::flush() {
  if (H5Fflush(f, H5F_SCOPE_GLOBAL) < 0) throw Error(f.path + ": flush failed (disk full?)");
  // H5Fflush hands the data to the kernel; fsync makes it survive a power loss too.
  void* handle = nullptr;
  if (H5Fget_vfd_handle(f, H5P_DEFAULT, &handle) >= 0 && handle != nullptr && fsync(*static_cast<int*>(handle)) != 0)
    throw Error(f.path + ": fsync failed: " + std::strerror(errno));
  durable_frames = n_frames;
  durable_samples = n_samples;
  durable_events = n_events;
}

std::string RecorderFile::cut_back_to_durable() noexcept {
  std::string why;
  auto cut = [&](hid_t ds, hsize_t rows) {
    if (ds < 0) return;
    h5::Handle space(H5Dget_space(ds), H5Sclose);
    std::vector<hsize_t> d(size_t(std::max(0, H5Sget_simple_extent_ndims(space))));
    if (d.empty() || H5Sget_simple_extent_dims(space, d.data(), nullptr) < 0 || d[0] <= rows) return;
    d[0] = rows;
    if (H5Dset_extent(ds, d.data()) < 0 && why.empty()) why = "cannot cut " + h5::where(ds) + " back";
  };
  // The index datasets first: should a later cut fail, what a reader sees as frames and
  // samples is already what the disk holds.
  for (hid_t ds : {frame_t.id(), frame_id.id(), pair_w.id(), pair_n.id(), pair_cov.id(), pred_seq.id(), pred_pub.id(),
                   pred_f.id(), pred_cov.id(), pred_q.id(), pred_flags.id(), images.id()})
    cut(ds, durable_frames);
  cut(forces_t.id(), durable_samples);
  cut(wrench.id(), durable_samples);
  cut(ev_t.id(), durable_events);
  cut(ev_json.id(), durable_events);
  n_frames = std::min(n_frames, durable_frames);
  n_samples = std::min(n_samples, durable_samples);
  n_events = std::min(n_events, durable_events);
  if (H5Fflush(f, H5F_SCOPE_GLOBAL) < 0 && why.empty()) why = "cannot flush after cutting back";
  return why;
}

}  // namespace nf::rt
