// config get, config set and inject: the feedback, the controller and its gains (set under the
// lease, only while not running); faults injected into the simulated rig.
#include <CLI/CLI.hpp>
#include <cstdio>
#include <iostream>
#include <nlohmann/json.hpp>

#include "commands.h"
#include "number_option.h"

namespace hasel::cli {

namespace {

using json = nlohmann::ordered_json;

}  // namespace

ConfigCommands add_config(CLI::App& app, ConfigSetOptions& opt) {
  auto* config = app.add_subcommand("config", "feedback, controller and gains");
  config->require_subcommand(1);
  auto* get = config->add_subcommand("get", "what is in effect");
  auto* set = config->add_subcommand("set", "change them (only while not running)");
  set->add_option("--feedback", opt.feedback, "mocap | self-sensing")->check(CLI::IsMember({"mocap", "self-sensing"}));
  set->add_option("--controller", opt.controller, "paper | ff-pi")->check(CLI::IsMember({"paper", "ff-pi"}));
  set->add_option("--kp", opt.kp, "ff-pi kp, kV/mm")->check(number_as_written("kV/mm", "KV_PER_MM"));
  set->add_option("--ki", opt.ki, "ff-pi ki, kV/(mm s)")->check(number_as_written("kV/(mm s)", "KV_PER_MM_S"));
  set->add_option("--lookahead", opt.lookahead, "ff-pi lookahead, s")->check(number_as_written("seconds", "SECONDS"));
  set->add_option("--kd", opt.kd, "ff-pi kd, kV s/mm")->check(number_as_written("kV s/mm", "KV_S_PER_MM"));
  return {get, set};
}

int cmd_config_get(const Client& c, const Options& o) {
  const auto m = c.call("GetInfo", &pb::Shoulder::Stub::GetInfo, pb::GetInfoRequest());
  json j{{"feedback", m.feedback()}, {"controller", m.controller()},
         {"ff_pi", {{"kp_kV_per_mm", m.ff_pi_gains().kp_kv_per_mm()}, {"ki_kV_per_mm_s", m.ff_pi_gains().ki_kv_per_mm_s()},
                    {"lookahead_s", m.ff_pi_gains().lookahead_s()}, {"kd_kV_s_per_mm", m.ff_pi_gains().kd_kv_s_per_mm()}}}};
  json paper = json::array();
  for (const auto& g : m.paper_gains().channel())
    paper.push_back({{"kp_V_per_mm", g.kp_v_per_mm()}, {"ki_V_per_mm_tick", g.ki_v_per_mm_tick()},
                     {"kd_V_tick_per_mm", g.kd_v_tick_per_mm()}});
  j["paper"] = paper;
  j["paper_gain_set"] = m.paper_gain_set();
  if (o.json) std::cout << j.dump(2) << "\n";
  else
    std::printf("feedback %s\ncontroller %s\nff-pi kp %g kV/mm, ki %g kV/(mm s), lookahead %g s, kd %g kV s/mm\npaper gains %s\n",
                m.feedback().c_str(), m.controller().c_str(), m.ff_pi_gains().kp_kv_per_mm(), m.ff_pi_gains().ki_kv_per_mm_s(),
                m.ff_pi_gains().lookahead_s(), m.ff_pi_gains().kd_kv_s_per_mm(), m.paper_gain_set().c_str());
  return kFinished;
}

int cmd_config_set(const Client& c, const Options& o, const ConfigSetOptions& opt) {
  const auto info_now = c.call("GetInfo", &pb::Shoulder::Stub::GetInfo, pb::GetInfoRequest());
  Lease l(c);
  pb::ConfigureRequest req;
  req.set_lease_id(l.id());
  if (opt.feedback == "mocap") req.set_feedback(pb::FEEDBACK_MOCAP);
  if (opt.feedback == "self-sensing") req.set_feedback(pb::FEEDBACK_SELF_SENSING);
  if (opt.controller == "paper") req.set_controller(pb::CONTROLLER_PAPER);
  if (opt.controller == "ff-pi") req.set_controller(pb::CONTROLLER_FF_PI);
  if (opt.kp || opt.ki || opt.lookahead || opt.kd) {
    auto* g = req.mutable_ff_pi_gains();
    g->set_kp_kv_per_mm(opt.kp.value_or(info_now.ff_pi_gains().kp_kv_per_mm()));
    g->set_ki_kv_per_mm_s(opt.ki.value_or(info_now.ff_pi_gains().ki_kv_per_mm_s()));
    g->set_lookahead_s(opt.lookahead.value_or(info_now.ff_pi_gains().lookahead_s()));
    g->set_kd_kv_s_per_mm(opt.kd.value_or(info_now.ff_pi_gains().kd_kv_s_per_mm()));
  }
  const auto r = c.call("Configure", &pb::Shoulder::Stub::Configure, req);
  if (o.json) std::cout << to_json(r) << "\n";
  else
    std::printf("feedback %s, controller %s, ff-pi kp %g ki %g lookahead %g kd %g\n",
                r.feedback() == pb::FEEDBACK_MOCAP ? "mocap" : "self-sensing",
                r.controller() == pb::CONTROLLER_PAPER ? "paper" : "ff-pi", r.ff_pi_gains().kp_kv_per_mm(),
                r.ff_pi_gains().ki_kv_per_mm_s(), r.ff_pi_gains().lookahead_s(), r.ff_pi_gains().kd_kv_s_per_mm());
  std::fflush(stdout);
  l.release();  // a refused or unanswered release is an error (arm)
  return kFinished;
}

CLI::App* add_inject(CLI::App& app, InjectOptions& opt) {
  auto* inject = app.add_subcommand("inject", "simulated rig: inject faults (config/faults format, t from now)");
  inject->add_option("--script", opt.script, "e.g. 't 0.2 theta1 open'");
  inject->add_flag("--clear", opt.clear, "clear active injected faults first");
  return inject;
}

int cmd_inject(const Client& c, const InjectOptions& opt) {
  Lease l(c);
  pb::InjectFaultRequest r;
  r.set_lease_id(l.id());
  r.set_script(opt.script);
  r.set_clear(opt.clear);
  const auto resp = c.call("InjectFault", &pb::Shoulder::Stub::InjectFault, r);
  std::printf("%s: injected\n", state_name(resp.state()));
  std::fflush(stdout);
  l.release();
  return kFinished;
}

}  // namespace hasel::cli
