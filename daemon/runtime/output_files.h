#pragma once
// Files the daemon writes into its session directory (recordings, calibration runs):
// where they may go, the names they get, and writing small ones whole or not at all.
// docs/cli.md "Writing files" says what each command does with them.
#include <filesystem>
#include <string>
#include <vector>

namespace nf::rt {

// Creates DIR if needed and checks that files can be made in it. "" when they can, else
// a sentence naming DIR and the system's reason ("Read-only file system", ...).
std::string output_dir_problem(const std::filesystem::path& dir);

// A name the daemon chooses itself never collides with what is there: STEM when no
// DIR/STEM+suffix exists for any of SUFFIXES, else STEM-2, STEM-3, ... ("" after 99).
// A name a user gives is refused instead (record_start: code "exists").
std::string free_stem(const std::filesystem::path& dir, const std::string& stem,
                      const std::vector<std::string>& suffixes);

// Writes TEXT to PATH through "PATH.tmp": written, flushed and fsync'd, then renamed over
// PATH, so PATH is always either its old or its new whole content. Throws nf::Error
// naming PATH and the system's reason (a full disk) after removing the temporary.
void write_text_atomically(const std::filesystem::path& path, const std::string& text);

}  // namespace nf::rt
