// stream, runs list and runs download: recordings, a fresh one from the state stream and the
// server's recorded runs, with an observer token.
#include <CLI/CLI.hpp>
#include <cstdint>
#include <cstdio>
#include <iostream>
#include <string>

#include "commands.h"
#include "number_option.h"
#include "replace_file.h"

namespace hasel::cli {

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
  f.write("sequence,t_s,state,ref_x_mm,ref_y_mm,ref_z_mm,est_x_mm,est_y_mm,est_z_mm,mocap_x_mm,mocap_y_mm,mocap_z_mm,"
          "cmd_phi1_kV,cmd_phi2_kV,cmd_theta1_kV,cmd_theta2_kV,sense_phi1_V,sense_phi2_V,sense_theta1_V,sense_theta2_V,"
          "fault\n");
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
    char line[512];
    std::snprintf(line, sizeof line, "%llu,%.4f,%s,%.4f,%.4f,%.4f,%.4f,%.4f,%.4f,%.4f,%.4f,%.4f,%.5f,%.5f,%.5f,%.5f,%.5f,%.5f,%.5f,%.5f,%s\n",
                  static_cast<unsigned long long>(s.sequence()), s.t_s(), state_name(s.state()), s.reference().x_mm(),
                  s.reference().y_mm(), s.reference().z_mm(), s.estimate().x_mm(), s.estimate().y_mm(),
                  s.estimate().z_mm(), s.mocap().x_mm(), s.mocap().y_mm(), s.mocap().z_mm(), s.commanded_kv(0),
                  s.commanded_kv(1), s.commanded_kv(2), s.commanded_kv(3), s.sensing_v(0), s.sensing_v(1),
                  s.sensing_v(2), s.sensing_v(3), s.latched_fault().c_str());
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
    for (const auto& r : m.runs())
      std::printf("%-22s %-14s %9llu B  RMSE %7.3f mm  %s\n", r.run_id().c_str(), r.status().c_str(),
                  static_cast<unsigned long long>(r.state_csv_bytes()), r.rmse_mm(), r.trajectory().substr(0, 60).c_str());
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
