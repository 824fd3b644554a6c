// The streaming writer (session/stream_writer.h), read back by the session reader and the
// events reader: the recorder's file format, without the recorder.
#include <sys/wait.h>
#include <unistd.h>

#include <cmath>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <opencv2/core.hpp>

#include "common/error.h"
#include "common/h5.h"
#include "session/events.h"
#include "session/format.h"
#include "session/session.h"
#include "session/session_file.h"
#include "session/stream_writer.h"
#include "session_fixture.h"

namespace nf::session {
namespace {

using testing::error_of;
using testing::TempDir;
using testing::write_import_dir;

constexpr int64_t kMs = 1'000'000;

// What the test writes, to compare with what is read back.
struct Written {
  std::vector<FrameRow> rows;
  std::vector<cv::Mat> images;
  std::vector<ForceSample> forces;
  std::vector<Event> events;
};

cv::Mat image_of(int i) {
  cv::Mat m(24, 32, CV_8UC3);
  for (int y = 0; y < m.rows; ++y)
    for (int x = 0; x < m.cols; ++x)
      for (int c = 0; c < 3; ++c) m.ptr<uint8_t>(y)[3 * x + c] = uint8_t(7 * i + x + 2 * y + 50 * c);
  return m;
}

// Frames 33 ms apart from 1 s, each with the 500 Hz samples of its span before it (as the
// recorder writes them), and an event every third frame.
void write_frames(StreamWriter& w, Written& out, int from, int n) {
  for (int i = from; i < from + n; ++i) {
    const int64_t t = 1000 * kMs + i * 33 * kMs;
    std::vector<ForceSample> s;
    for (int64_t ts = t - 32 * kMs; ts <= t; ts += 2 * kMs) {
      ForceSample f;
      f.t_ns = ts;
      f.w = {0.001 * double(ts / kMs), -0.5, 1.0 + i, 0.01, 0.02, 0.03};
      s.push_back(f);
    }
    w.append_forces(s);
    out.forces.insert(out.forces.end(), s.begin(), s.end());
    FrameRow r;
    r.t_ns = t;
    r.frame_id = 1000 + i;
    r.pair_wrench = {0.1 * i, 0.2, 0.3, 0.4, 0.5, 0.6};
    r.pair_n = 9;
    r.covered = i % 2 == 0;
    r.seq = i + 1;
    r.publish_t_ns = t + 5 * kMs;
    if (i % 4 != 3) r.force = {0.5 * i, -0.25, 2.0}, r.cov = {1, 2, 3, 4, 5, 6, 7, 8, 9}, r.quality = 0.01 * i;
    r.flags = 1 | 2 | (i % 4 != 3 ? 8 | 64 : 0);
    cv::Mat im = image_of(i);
    w.append_frame(r, im);
    out.rows.push_back(r);
    out.images.push_back(im);
    if (i % 3 == 0) {
      const Event e{t + 1, R"({"event": "tick", "frame": )" + std::to_string(i) + "}"};
      w.append_event(e.t_ns, e.json);
      out.events.push_back(e);
    }
  }
}

// Every frame, sample and event of `want` up to the counts read, equal in the file.
void expect_file_holds(const std::filesystem::path& file, const Written& want, size_t frames, size_t samples,
                       size_t events) {
  const Session s = read_session_h5(file);
  EXPECT_TRUE(s.warnings.empty()) << s.warnings.front();
  ASSERT_EQ(s.frame_count(), frames);
  ASSERT_EQ(s.forces.size(), samples);
  for (size_t i = 0; i < frames; ++i) {
    EXPECT_EQ(s.frame_t_ns[i], want.rows[i].t_ns) << i;
    EXPECT_EQ(cv::norm(s.frames->read(i), want.images[i], cv::NORM_INF), 0.0) << i;
  }
  for (size_t i = 0; i < samples; ++i) {
    EXPECT_EQ(s.forces[i].t_ns, want.forces[i].t_ns) << i;
    EXPECT_EQ(s.forces[i].w, want.forces[i].w) << i;
  }
  const std::vector<Event> ev = read_events(file);
  ASSERT_EQ(ev.size(), events);
  for (size_t i = 0; i < events; ++i) {
    EXPECT_EQ(ev[i].t_ns, want.events[i].t_ns) << i;
    EXPECT_EQ(ev[i].json, want.events[i].json) << i;
  }
}

TEST(StreamWriter, RoundTripsFramesForcesPairingPredictionsAndEventsThroughTheReaders) {
  TempDir d("stream");
  const auto file = d.p / "rec.h5";
  Written want;
  {
    auto w = StreamWriter::create(file, {{"subject", "P07"}}, image_of(0), 0);
    write_frames(*w, want, 0, 10);
    const std::string long_json = R"({"event": "long", "text": ")" + std::string(2000, 'x') + "\"}";
    w->append_event(5, long_json);  // cut at kEventBytes - 1: stored, no longer JSON
    want.events.push_back({5, long_json.substr(0, format::kEventBytes - 1)});
    w->flush();
    EXPECT_EQ(w->durable().frames, 10u);
    EXPECT_EQ(w->durable().events, want.events.size());
  }
  expect_file_holds(file, want, 10, want.forces.size(), want.events.size());
  const Session s = read_session_h5(file);
  EXPECT_EQ(s.subject(), "P07");
  EXPECT_EQ(s.width, 32);
  EXPECT_EQ(s.channels, 3);
  EXPECT_EQ(s.depth_bits, 8);
  // The recorder's datasets, as docs/daemon.md lists them.
  h5::File f = h5::File::open_read(file);
  std::vector<int64_t> n(10), id(10), covered(10), flags(10);
  std::vector<double> cov(90), force(30), pair(60);
  h5::read_rows(h5::open_dataset(f, "pairing/n_samples"), H5T_NATIVE_INT64, 0, 10, n.data());
  h5::read_rows(h5::open_dataset(f, "frames/frame_id"), H5T_NATIVE_INT64, 0, 10, id.data());
  h5::read_rows(h5::open_dataset(f, "pairing/covered"), H5T_NATIVE_INT64, 0, 10, covered.data());
  h5::read_rows(h5::open_dataset(f, "predictions/flags"), H5T_NATIVE_INT64, 0, 10, flags.data());
  h5::read_rows(h5::open_dataset(f, "predictions/cov"), H5T_NATIVE_DOUBLE, 0, 10, cov.data());
  h5::read_rows(h5::open_dataset(f, "predictions/force"), H5T_NATIVE_DOUBLE, 0, 10, force.data());
  h5::read_rows(h5::open_dataset(f, "pairing/wrench"), H5T_NATIVE_DOUBLE, 0, 10, pair.data());
  for (size_t i = 0; i < 10; ++i) {
    const FrameRow& r = want.rows[i];
    EXPECT_EQ(n[i], 9);
    EXPECT_EQ(id[i], r.frame_id);
    EXPECT_EQ(covered[i], r.covered ? 1 : 0);
    EXPECT_EQ(flags[i], r.flags);
    for (size_t k = 0; k < 6; ++k) EXPECT_EQ(pair[6 * i + k], r.pair_wrench[k]);
    for (size_t k = 0; k < 3; ++k)
      EXPECT_TRUE(force[3 * i + k] == r.force[k] || (std::isnan(force[3 * i + k]) && std::isnan(r.force[k]))) << i;
    if (i % 4 != 3) {
      for (size_t k = 0; k < 9; ++k) EXPECT_EQ(cov[9 * i + k], double(k + 1));  // row-major as given
    }
  }
  EXPECT_EQ(h5::get_attr_string(f, "format"), "nailforce-session");
  EXPECT_EQ(h5::get_attr_string(f, "source"), "nailforced");
  // Every dataset the format defines is there, with its shape.
  EXPECT_EQ(error_of([&] { check_recording(file); }), "");
}

TEST(StreamWriter, AppendContinuesTheFileAndItsEvents) {
  TempDir d("stream");
  const auto file = d.p / "rec.h5";
  Written want;
  {
    auto w = StreamWriter::create(file, {}, image_of(0), 3);
    write_frames(*w, want, 0, 4);
  }
  {
    auto w = StreamWriter::append(file, image_of(0));
    EXPECT_EQ(w->rows().frames, 4u);
    EXPECT_EQ(w->last_force_t_ns(), want.forces.back().t_ns);
    // A sample not after the file's newest is refused: /forces/t_ns stays increasing.
    EXPECT_NE(error_of([&] { w->append_forces({want.forces.back()}); }).find("strictly increasing"),
              std::string::npos);
    write_frames(*w, want, 4, 5);
  }
  expect_file_holds(file, want, 9, want.forces.size(), want.events.size());
  // Another camera format cannot append.
  EXPECT_NE(error_of([&] { (void)StreamWriter::append(file, cv::Mat(10, 10, CV_8UC3)); }).find("cannot append"),
            std::string::npos);
}

TEST(StreamWriter, AFrameOfAnotherSizeOrDepthIsRefusedAndNothingOfItIsWritten) {
  // The image is written from its own buffer by the file's frame size: a smaller one was
  // read past its end.
  TempDir d("stream");
  const auto file = d.p / "rec.h5";
  Written want;
  {
    auto w = StreamWriter::create(file, {}, image_of(0), 0);
    write_frames(*w, want, 0, 2);
    cv::Mat small(12, 16, CV_8UC3, cv::Scalar(1, 2, 3)), deep(24, 32, CV_16UC3, cv::Scalar(1, 2, 3));
    FrameRow r;
    r.t_ns = want.rows.back().t_ns + 33 * kMs;
    EXPECT_EQ(error_of([&] { w->append_frame(r, small); }),
              file.string() + ": a frame of 16x12x3, expected the recording's 32x24x3");
    EXPECT_NE(error_of([&] { w->append_frame(r, deep); }), "");
    EXPECT_EQ(w->rows().frames, 2u);
  }
  expect_file_holds(file, want, 2, want.forces.size(), want.events.size());
}

TEST(StreamWriter, NeverOverwritesAFile) {
  TempDir d("stream");
  const auto file = d.p / "taken.h5";
  testing::write_file(file, "someone's data");
  EXPECT_THROW((void)StreamWriter::create(file, {}, image_of(0), 0), FileExists);
  EXPECT_EQ(std::filesystem::file_size(file), 14u);
  EXPECT_NE(error_of([&] { (void)StreamWriter::create(d.p / "no-dir" / "x.h5", {}, image_of(0), 0); })
                .find("cannot create: No such file or directory"),
            std::string::npos);
  EXPECT_FALSE(std::filesystem::exists(d.p / "no-dir"));
}

TEST(StreamWriter, RowsAfterTheLastFlushAreCutBackAfterAWriteFailure) {
  // What the recorder does when a write or flush fails (a full disk): the file goes back
  // to the last flush, and the reader reads exactly that, with no warning.
  TempDir d("stream");
  const auto file = d.p / "cut.h5";
  Written want;
  size_t samples = 0, events = 0;
  {
    auto w = StreamWriter::create(file, {}, image_of(0), 0);
    write_frames(*w, want, 0, 6);
    w->flush();
    samples = want.forces.size(), events = want.events.size();
    write_frames(*w, want, 6, 5);
    EXPECT_EQ(w->rows().frames, 11u);
    EXPECT_EQ(w->cut_back_to_durable(), "");
    EXPECT_EQ(w->rows().frames, 6u);
    EXPECT_EQ(w->rows().samples, samples);
    EXPECT_EQ(w->last_force_t_ns(), want.forces[samples - 1].t_ns);
  }
  expect_file_holds(file, want, 6, samples, events);
}

TEST(StreamWriter, AKilledWriterLeavesAFileTheReadersReadUpToItsLastFlush) {
  // A recorder killed mid-recording leaves its file marked "open for SWMR writing"; the
  // session reader and the events reader still read it: every row the last flush made
  // durable, and never a row that was not written whole.
  TempDir d("stream");
  const auto file = d.p / "killed.h5";
  Written want;
  const pid_t pid = fork();
  ASSERT_GE(pid, 0);
  if (pid == 0) {
    Written w_child;
    auto w = StreamWriter::create(file, {}, image_of(0), 0);
    write_frames(*w, w_child, 0, 6);
    w->flush();
    write_frames(*w, w_child, 6, 3);
    _exit(0);  // no close, no flush: as a SIGKILL leaves it
  }
  int status = 0;
  ASSERT_EQ(waitpid(pid, &status, 0), pid);
  ASSERT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0);
  {
    // The same rows, to compare with (written to a file of its own).
    auto w = StreamWriter::create(d.p / "same.h5", {}, image_of(0), 0);
    write_frames(*w, want, 0, 9);
  }
  Session s;
  ASSERT_EQ(error_of([&] { s = read_session_h5(file); }), "");
  ASSERT_GE(s.frame_count(), 6u);
  ASSERT_LE(s.frame_count(), 9u);
  for (size_t i = 0; i < s.frame_count(); ++i) {
    EXPECT_EQ(s.frame_t_ns[i], want.rows[i].t_ns) << i;
    EXPECT_EQ(cv::norm(s.frames->read(i), want.images[i], cv::NORM_INF), 0.0) << i;
  }
  ASSERT_GE(s.forces.size(), size_t(6 * 17));
  for (size_t i = 0; i < s.forces.size(); ++i) EXPECT_EQ(s.forces[i].t_ns, want.forces[i].t_ns) << i;
  std::vector<Event> ev;
  ASSERT_EQ(error_of([&] { ev = read_events(file); }), "");
  ASSERT_GE(ev.size(), 2u);  // frames 0 and 3
  for (size_t i = 0; i < ev.size(); ++i) EXPECT_EQ(ev[i].json, want.events[i].json);
  EXPECT_EQ(error_of([&] { check_recording(file); }), "");
}

TEST(StreamWriter, TheRecordingCheckNamesWhatIsMissing) {
  TempDir d("stream");
  write_import_dir(d.p / "in", 3);
  write_session_h5(open_session(d.p / "in"), d.p / "import.h5");
  EXPECT_EQ(error_of([&] { check_recording(d.p / "import.h5"); }),
            (d.p / "import.h5").string() + ": /frames/frame_id is missing (expected in a recording, docs/daemon.md)");
  EXPECT_TRUE(read_events(d.p / "import.h5").empty());  // an import has no events
  EXPECT_NE(error_of([&] { check_recording(d.p / "none.h5"); }).find("none.h5: no such file"), std::string::npos);
}

}  // namespace
}  // namespace nf::session
