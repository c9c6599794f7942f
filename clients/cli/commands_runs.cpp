// stream, runs list and runs download: recordings, a fresh one from the state stream and the
// server's recorded runs, with an observer token.
#include <CLI/CLI.hpp>
#include <cstdint>
#include <cstdio>
#include <iostream>
#include <string>

#include "commands.h"
#include "hasel/common/channels.h"
#include "hasel/common/tick_schema.h"
#include "number_option.h"
#include "replace_file.h"

namespace hasel::cli {

namespace {

/// One tick as a row of tick_schema::core_columns(), formatted as shoulderd's recorder writes it.
std::string csv_row(const pb::RigState& s) {
  std::string o;
  char b[64];
  const auto put = [&](const char* fmt, double x) {
    std::snprintf(b, sizeof b, fmt, x);
    o += b;
  };
  o += std::to_string(s.sequence());
  put(",%.4f", s.t_s());
  (o += ',') += state_name(s.state());
  for (const pb::Vector3* v : {&s.reference(), &s.estimate(), &s.mocap()}) {
    put(",%.4f", v->x_mm());
    put(",%.4f", v->y_mm());
    put(",%.4f", v->z_mm());
  }
  for (bool x : {s.estimate_valid(), s.estimate_in_range(), s.mocap_valid()}) o += x ? ",1" : ",0";
  for (const auto* a : {&s.q_ref_mm(), &s.q_est_mm(), &s.commanded_kv(), &s.sensing_v()})
    for (int c = 0; c < static_cast<int>(kChannelNames.size()); ++c) put(",%.5f", c < a->size() ? (*a)[c] : 0.0);
  ((o += ',') += s.latched_fault()) += ',';
  o += s.latched_fault_channel();
  put(",%.3e", s.tick_compute_s());
  (o += ',') += std::to_string(s.overruns());
  return o + "\n";
}

}  // namespace

CLI::App* add_stream(CLI::App& app, StreamOptions& opt) {
  auto* stream = app.add_subcommand("stream", "write the state stream to CSV");
  stream->add_option("--csv", opt.csv_path, "output file")->required();
  stream->add_option("--duration", opt.duration_s, "rig seconds, in (0, 604800]")
      ->capture_default_str()
      ->check(number_in(kDurationRange, "SECONDS"));
  stream->add_option("--rate", opt.rate_hz, "rows per rig second, in [0, 10000] (0: every tick)")
      ->capture_default_str()
      ->check(number_in(kRateRange, "HZ"));
  return stream;
}

int cmd_stream(const Client& c, const StreamOptions& opt) {
  // Into a temporary beside the file, renamed over it at the end (docs/CLI.md): a stream that
  // never starts (no server, a refused token) leaves the file the user had as it was. Ctrl-C ends
  // the stream like its duration does, so the rows so far are kept; after a kill they are in
  // FILE.partial-XXXXXX. Created before connecting: an unwritable place fails at once.
  ReplaceFile f(opt.csv_path, "--csv", ReplaceFile::OnWriteError::kKeep);
  // docs/DATA.md's columns, the same as shoulderd's state.csv (common/tick_schema.h).
  f.write(tick_schema::csv_header(tick_schema::core_columns()));
  grpc::ClientContext ctx;
  c.prepare(ctx, false);
  ActiveCall a(&ctx);
  pb::StreamStateRequest req;
  req.set_rate_hz(opt.rate_hz);
  auto r = c.stub().StreamState(&ctx, req);
  pb::RigState s;
  double t0 = -1;
  std::size_t rows = 0;
  while (r->Read(&s)) {
    if (t0 < 0) t0 = s.t_s();
    if (s.t_s() - t0 >= opt.duration_s) {
      ctx.TryCancel();
      break;
    }
    const std::string line = csv_row(s);
    f.write(line);
    ++rows;
  }
  const auto st = r->Finish();
  if (t0 < 0) {  // not one state: nothing recorded, the file stays as it was
    if (g_interrupted) return kInterrupted;
    if (st.ok()) throw RpcFailure{"StreamState", grpc::Status(grpc::StatusCode::UNKNOWN, "ended before its first state")};
    throw RpcFailure{"StreamState", st};
  }
  f.commit();
  std::printf("%zu rows to %s\n", rows, opt.csv_path.c_str());
  if (g_interrupted) return kInterrupted;
  // Cut short (CANCELLED is the duration's end): the rows so far are kept, and the exit code says so.
  if (!st.ok() && st.error_code() != grpc::StatusCode::CANCELLED) throw RpcFailure{"StreamState", st};
  return kFinished;
}

RunsCommands add_runs(CLI::App& app, RunsDownloadOptions& opt) {
  auto* runs = app.add_subcommand("runs", "recorded runs");
  runs->require_subcommand(1);
  auto* list = runs->add_subcommand("list", "list the recorded runs");
  auto* download = runs->add_subcommand("download", "download one file of a run");
  download->add_option("run_id", opt.run_id, "from 'runs list'")->required();
  download->add_option("--file", opt.file, "state.csv | meta.json")->capture_default_str();
  download->add_option("--out", opt.out_path, "output path (default: <run_id>-<file>)");
  return {list, download};
}

int cmd_runs_list(const Client& c, const Options& o) {
  const auto m = c.call("ListRuns", &pb::Shoulder::Stub::ListRuns, pb::ListRunsRequest());
  if (o.json) {
    std::cout << to_json(m) << "\n";
  } else {
    for (const auto& r : m.runs()) {
      char rmse[32] = "RMSE       - mm";  // -1: still running, or not known on this run
      if (r.rmse_mm() >= 0) std::snprintf(rmse, sizeof rmse, "RMSE %7.3f mm", r.rmse_mm());
      // The trajectory by name and parameters (shoulderd writes them, defaults filled in).
      std::printf("%-22s %-14s %9llu B  %s  %s\n", r.run_id().c_str(), r.status().c_str(),
                  static_cast<unsigned long long>(r.state_csv_bytes()), rmse, r.trajectory().c_str());
    }
  }
  return kFinished;
}

int cmd_runs_download(const Client& c, const RunsDownloadOptions& opt) {
  const std::string path = opt.out_path.empty() ? opt.run_id + "-" + opt.file : opt.out_path;
  // Into a temporary beside the file, renamed over it once the whole file has arrived: a failed
  // download (an unknown run, no server, Ctrl-C) leaves the file the user had as it was.
  ReplaceFile f(path, "--out");
  grpc::ClientContext ctx;
  c.prepare(ctx, false);
  ActiveCall a(&ctx);
  pb::DownloadRunRequest req;
  req.set_run_id(opt.run_id);
  req.set_file(opt.file);
  auto r = c.stub().DownloadRun(&ctx, req);
  pb::FileChunk ch;
  std::uint64_t n = 0;
  while (r->Read(&ch)) {
    f.write(ch.data());
    n += ch.data().size();
  }
  const auto st = r->Finish();
  if (!st.ok()) throw RpcFailure{"DownloadRun", st};  // ~ReplaceFile removes the temporary
  f.commit();
  std::printf("%llu bytes to %s\n", static_cast<unsigned long long>(n), path.c_str());
  return kFinished;
}

}  // namespace hasel::cli
