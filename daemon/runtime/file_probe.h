#pragma once
// Reading a damaged HDF5 file can crash or hang libhdf5 itself (docs/reliability.md: the
// fuzzer found a segfault and a >10 min loop in Debian's 1.10.8 on damaged model files),
// which would take the daemon — and its control loop — down with it. So before the daemon
// reads a model or atlas file in-process, a fresh child process (`nailforced --probe KIND
// PATH`, spawned, not forked from the threaded daemon) reads it first: a crash, a hang or a
// refusal there becomes an nf::Error here, and the daemon goes on with what it had.
#include <filesystem>
#include <string>

namespace nf::rt {

// The executable that answers `--probe KIND PATH` (nailforced sets its own at start-up).
// Unset (tests linking the runtime directly): probe_file does nothing.
void set_probe_executable(std::string exe);

// KIND: "model", "atlas" or "calibration-session". Throws nf::Error naming the file when the probe crashes (the
// signal), runs past timeout_ms (it is killed), or refuses the file (its message).
void probe_file(const std::string& kind, const std::filesystem::path& path, int timeout_ms = 10000);

// The child's side: reads PATH as KIND in this process. Returns the exit status
// (0 readable, 1 refused with the message on stderr, 2 usage).
int run_probe(const std::string& kind, const std::string& path);

}  // namespace nf::rt
