// nailforce-phantom: write a synthetic fingernail-imaging session as an import directory.
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <cstring>
#include <string>

#include <CLI/CLI.hpp>

#include "common/error.h"
#include "common/output_files.h"
#include "tools/phantom/phantom.h"

namespace {

cv::Size parse_size(const std::string& s) {
  const auto x = s.find('x');
  if (x == std::string::npos) throw nf::Error("--size must look like 320x240, got '" + s + "'");
  try {
    size_t a = 0, b = 0;
    const int w = std::stoi(s.substr(0, x), &a);
    const int h = std::stoi(s.substr(x + 1), &b);
    if (a != x || b != s.size() - x - 1) throw std::invalid_argument("trailing");
    return {w, h};
  } catch (const std::exception&) {
    throw nf::Error("--size must look like 320x240, got '" + s + "'");
  }
}

}  // namespace

int main(int argc, char** argv) {
  using namespace nf::phantom;
  SessionOptions o;
  std::string out_dir, band = "0.1:1.5", size = "320x240", kind = "cartesian", order = "serpentine", frames = "hold-end";
  bool no_pose = false, force = false, quiet = false, list_families = false;

  std::string family_help = "Population family (default: classic):";
  for (const auto& f : families()) family_help += "\n  " + f.name + (f.held_back ? " [HELD BACK]" : "") + ": " + f.description;
  CLI::App app{"nailforce-phantom: synthetic fingernail-coloration sessions (import format)"};
  app.add_flag("--list-families", list_families, "List the population families and exit");
  auto* out_opt = app.add_option("-o,--out", out_dir, "Output directory (written as DIR.tmp-PID, then renamed)");
  app.add_option("--family", o.family, family_help);
  app.add_option("--subject", o.subject, "Subject index (finger anatomy and physiology)")->capture_default_str();
  app.add_option("--subject-seed", o.subject_seed, "Population seed for the subject")->capture_default_str();
  app.add_option("--seed", o.seed, "Session seed (noise, pose, lighting, order)")->capture_default_str();
  app.add_option("--finger", o.finger, "Finger name written to meta.json")->capture_default_str();
  app.add_option("--trajectory", kind,
                 "cartesian | cylindrical | random | smooth (grasp-like forces, --frames all)")
      ->check(CLI::IsMember({"cartesian", "cylindrical", "random", "smooth"}))->capture_default_str();
  app.add_option("--duration", o.trajectory.duration_s, "Smooth trajectory: length of the grasp [s]")
      ->capture_default_str();
  app.add_option("--band", band, "Smooth trajectory: frequency band LO:HI [Hz]")->capture_default_str();
  app.add_option("--order", order,
                 "serpentine (small steps; random: nearest-neighbour path) | shuffled")
      ->check(CLI::IsMember({"serpentine", "shuffled"}))->capture_default_str();
  app.add_option("--points", o.trajectory.points,
                 "Grid: subsample (refining df) to exactly N setpoints; random: N points (default 200)");
  app.add_option("--df", o.trajectory.df, "Grid spacing [N]")->capture_default_str();
  app.add_option("--mu", o.trajectory.mu, "Friction cone slope")->capture_default_str();
  app.add_option("--fz-min", o.trajectory.fz_min, "Minimum normal force [N]")->capture_default_str();
  app.add_option("--fz-max", o.trajectory.fz_max, "Maximum normal force [N]")->capture_default_str();
  app.add_option("--fs-max", o.trajectory.fs_max, "Maximum shear magnitude [N]")->capture_default_str();
  app.add_option("--hold", o.trajectory.hold_s, "Hold per setpoint [s]")->capture_default_str();
  app.add_option("--ramp", o.trajectory.ramp_s, "Ramp between setpoints [s]")->capture_default_str();
  app.add_option("--frames", frames, "hold-end (one frame per setpoint) | all (continuous at --fps)")
      ->check(CLI::IsMember({"hold-end", "all"}))->capture_default_str();
  app.add_option("--size", size, "Image size WxH")->capture_default_str();
  app.add_option("--exposure-us", o.exposure_us, "Exposure [us]")->capture_default_str();
  app.add_option("--fps", o.fps, "Camera rate for --frames all and --directions")->capture_default_str();
  app.add_option("--force-hz", o.force_hz, "Force sensor rate [Hz]")->capture_default_str();
  app.add_flag("--no-pose-jitter", no_pose, "Finger stays at its nominal pose");
  app.add_flag("--directions", o.directions, "Direction-classifier recordings (000) with labels.csv");
  app.add_option("--recordings", o.recordings, "Recordings in --directions mode")->capture_default_str();
  app.add_option("--per-class", o.frames_per_class, "Frames per class per recording")->capture_default_str();
  app.add_option("--png-compression", o.png_compression, "PNG compression level 0-9")->capture_default_str();
  app.add_option("--threads", o.threads, "Render threads")->capture_default_str();
  app.add_flag("--force", force, "Replace an existing output directory that holds only an earlier phantom session");
  app.add_flag("-q,--quiet", quiet, "No progress output");

  CLI11_PARSE(app, argc, argv);
  if (list_families) {
    for (const auto& f : families())
      std::printf("%-16s %s%s\n", f.name.c_str(), f.held_back ? "[HELD BACK] " : "", f.description.c_str());
    return 0;
  }
  if (out_opt->count() == 0) {
    std::fprintf(stderr, "nailforce-phantom: --out is required\n");
    return 2;
  }
  nf::out::remove_temporaries_on_signals();  // Ctrl-C leaves no DIR.tmp-<pid> behind

  try {
    o.size = parse_size(size);
    if (!o.family.empty()) {
      (void)family_info(o.family);
      const Subject subj = session_subject(o);
      if (app.count("--size") == 0 && subj.camera_size.width > 0) o.size = subj.camera_size;
    }
    {
      const auto colon = band.find(':');
      try {
        if (colon == std::string::npos) throw std::invalid_argument("no colon");
        o.trajectory.f_lo_hz = std::stod(band.substr(0, colon));
        o.trajectory.f_hi_hz = std::stod(band.substr(colon + 1));
      } catch (const std::exception&) {
        throw nf::Error("--band must look like 0.1:1.5, got '" + band + "'");
      }
    }
    o.pose_jitter = !no_pose;
    o.trajectory.kind = kind == "cartesian"     ? TrajectoryKind::Cartesian
                        : kind == "cylindrical" ? TrajectoryKind::Cylindrical
                        : kind == "smooth"      ? TrajectoryKind::Smooth
                                                : TrajectoryKind::Random;
    o.trajectory.order = order == "shuffled" ? Order::Shuffled : Order::Serpentine;
    o.frames = frames == "all" ? FrameMode::All : FrameMode::HoldEnd;
    if (o.directions && app.count("--frames") > 0)
      throw nf::Error("--frames does not apply to --directions");
    if (!o.directions && (app.count("--recordings") > 0 || app.count("--per-class") > 0))
      throw nf::Error("--recordings and --per-class need --directions");

    const bool tty = !quiet && isatty(STDERR_FILENO);
    const auto start = std::chrono::steady_clock::now();
    Progress progress;
    if (tty) {
      progress = [start](size_t done, size_t total) {
        if (done % 10 != 0 && done != total) return;
        const double el =
            std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
        std::fprintf(stderr, "\rnailforce-phantom: frame %zu/%zu  %.1f s", done, total, el);
        if (done == total) std::fputc('\n', stderr);
      };
    }
    write_import_dir(o, out_dir, progress, force);
    if (!quiet) {
      const double el = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
      std::fprintf(stderr, "nailforce-phantom: wrote %s in %.1f s\n", out_dir.c_str(), el);
    }
  } catch (const nf::Error& e) {
    const char* msg = e.what();
    if (std::strncmp(msg, "phantom: ", 9) == 0) msg += 9;
    std::fprintf(stderr, "nailforce-phantom: %s\n", msg);
    return 1;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "nailforce-phantom: error: %s\n", e.what());
    return 1;
  }
  return 0;
}
