#pragma once
// The CLI's direction subcommands (docs/direction.md, docs/cli.md):
//   nailforce atlas build SESSION... -o ATLAS.h5     train a direction atlas (000)
//   nailforce atlas sweep --train S... --test S... -o DIR   accuracy against resolution (000 Fig. 22)
//   nailforce classify ATLAS.h5 SESSION... [--json]  classify and score labelled sessions
//
// Exit codes: 0 done; 1 bad input (the message names the file, field and value); 3 classify
// ran but the accuracy is below --min-accuracy.
#include <CLI/CLI.hpp>
#include <memory>

namespace nf::cli {

class AtlasCommands {
 public:
  explicit AtlasCommands(CLI::App& app);
  ~AtlasCommands();
  // After app.parse(): true when one of these subcommands was chosen; rc is its exit code.
  // Throws nf::Error for bad input (main() reports it and exits 1).
  bool dispatch(int& rc);

 private:
  struct Impl;
  std::unique_ptr<Impl> d_;
};

}  // namespace nf::cli
