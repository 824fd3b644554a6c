// nailforced: the nailforce daemon. docs/daemon.md.
//   nailforced [--config FILE] [--check]
#include <unistd.h>

#include <cstdio>
#include <cstring>
#include <string>

#include "daemon/runtime/config.h"
#include "daemon/runtime/daemon.h"
#include "daemon/runtime/file_probe.h"
#include "daemon/runtime/log.h"
#include "common/error.h"
#include "daemon/sim/rig_world.h"
#include "nailforce/version.h"

namespace {
constexpr int kExitConfig = 78;  // EX_CONFIG: systemd does not restart on it (RestartPreventExitStatus)
constexpr int kExitStart = 1;     // start-up failure (device, socket, model contents): restarted

void usage() {
  std::fprintf(stderr,
               "usage: nailforced [--config FILE] [--check] [--version]\n"
               "  --config FILE  configuration (default /etc/nailforce/nailforced.toml, or $NAILFORCED_CONFIG)\n"
               "  --check        validate the configuration and exit\n");
}
}  // namespace

int main(int argc, char** argv) {
  std::string config = "/etc/nailforce/nailforced.toml";
  if (const char* e = std::getenv("NAILFORCED_CONFIG"); e && *e) config = e;
  bool check = false;
  // The child side of nf::rt::probe_file (daemon/runtime/file_probe.h).
  if (argc == 4 && std::strcmp(argv[1], "--probe") == 0) return nf::rt::run_probe(argv[2], argv[3]);
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if ((a == "--config" || a == "-c") && i + 1 < argc) {
      config = argv[++i];
    } else if (a.rfind("--config=", 0) == 0) {
      config = a.substr(9);
    } else if (a == "--check") {
      check = true;
    } else if (a == "--version") {
      std::printf("nailforced %s\n", NF_VERSION);
      return 0;
    } else if (a == "--help" || a == "-h") {
      usage();
      return 0;
    } else {
      std::fprintf(stderr, "<3>nailforced: unknown argument '%s'\n", a.c_str());
      usage();
      return 64;
    }
  }
  // The composition root: the one place that knows the sim rig (scripts/layers.txt: this
  // file is its own layer above the runtime). The runtime sees it as a SimWorldKind.
  const nf::drivers::SimWorldKind sim = nf::sim::rig_world_kind();
  nf::rt::DaemonConfig cfg;
  try {
    cfg = nf::rt::load_config(config, sim);
  } catch (const nf::Error& e) {
    NF_LOG_ERR("configuration refused: %s", e.what());
    return kExitConfig;
  }
  if (check) {  // load_config ran every check that needs no device (config.h)
    std::printf("%s: OK\n", config.c_str());
    return 0;
  }
  {
    char exe[4096];
    const ssize_t n = readlink("/proc/self/exe", exe, sizeof exe - 1);
    if (n > 0) nf::rt::set_probe_executable(std::string(exe, size_t(n)));
  }
  try {
    nf::rt::Daemon d(std::move(cfg), sim);
    return d.run();
  } catch (const nf::rt::ConfigError& e) {
    NF_LOG_ERR("configuration refused: %s", e.what());
    return kExitConfig;
  } catch (const nf::Error& e) {  // a device, socket or file that failed: systemd may retry
    NF_LOG_ERR("start-up failed: %s", e.what());
    return kExitStart;
  } catch (const std::exception& e) {
    NF_LOG_ERR("internal error: %s", e.what());
    return kExitStart;
  }
}
