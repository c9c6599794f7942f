#include "hasel/rig/rig_assembly.h"

namespace hasel::rig {

RigAssembly::RigAssembly(const RigDevices& d, const RigAssemblyConfig& cfg) {
  if (cfg.watchdog_stale.count() > 0) {
    watchdog_ = std::make_unique<safety::Watchdog>(d.amplifiers, cfg.watchdog_stale);
    watchdog_->set_hv_enable(d.hv_enable);  // the enable line first on a trip, then the outputs
  }
  supervisor_ = std::make_unique<safety::Supervisor>(d.amplifiers, cfg.supervisor, watchdog_.get());
  supervisor_->set_hv_enable(d.hv_enable);  // off until the supervisor arms
  loop_ = std::make_unique<RigLoop>(d.daq, d.mocap, d.amplifiers, *supervisor_, cfg.loop);
  loop_->set_interlock(d.interlock);
  loop_->set_watchdog(watchdog_.get());
}

}  // namespace hasel::rig
