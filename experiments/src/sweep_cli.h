#pragma once
// `shoulder-sim sweep`: the paper protocol over seeds and sim.plant overrides, on every core.
#include <string>
#include <vector>

namespace hasel::experiments {

struct SweepCliOptions {
  std::string config;             ///< the rig config the points modify
  std::string seeds = "1-5";      ///< --seeds
  std::vector<std::string> sets;  ///< --set KEY=V1,V2,...: one sim.plant key's values (a grid)
  unsigned jobs = 0;              ///< --jobs; 0: every core
  std::string json_path, csv_path;  ///< --json-out, --csv-out ("" none)
  bool json = false;              ///< --json: the summary as JSON on stdout
  bool progress = true;           ///< a progress bar on stderr (off with --no-progress)
};

/// Runs the sweep and prints its summary table. Returns the exit code (0; 1 when a run failed to
/// be made at all). Throws InvalidArgument for a bad --seeds or --set, naming it.
int run_sweep_command(const SweepCliOptions& o);

}  // namespace hasel::experiments
