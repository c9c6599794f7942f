// Names the calling thread, so `top -H`, `ps -L`, gdb and `perf sched` tell shoulderd's threads
// apart (the loop from the watchdog from the gRPC workers). Linux allows 15 characters; a longer
// name is cut, never refused. Best effort: a failure changes nothing the rig does.
#pragma once

#include <pthread.h>

#include <cstring>
#include <string_view>

namespace hasel {

inline void name_this_thread(std::string_view name) noexcept {
  char buf[16] = {};
  std::memcpy(buf, name.data(), name.size() < 15 ? name.size() : 15);
  (void)pthread_setname_np(pthread_self(), buf);
}

}  // namespace hasel
