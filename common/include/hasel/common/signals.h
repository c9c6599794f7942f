#pragma once
// SIGINT and SIGTERM handled by sigwait on one thread (shoulderd, qtm-sim, shoulderctl): block them
// in the calling thread before any other thread starts, so every thread inherits the mask and
// none is interrupted in a syscall.
#include <csignal>
#include <pthread.h>

namespace hasel {

/// Blocks SIGINT and SIGTERM in the calling thread; returns the set to sigwait on.
inline sigset_t block_termination_signals() {
  sigset_t sigs;
  sigemptyset(&sigs);
  sigaddset(&sigs, SIGINT);
  sigaddset(&sigs, SIGTERM);
  pthread_sigmask(SIG_BLOCK, &sigs, nullptr);
  return sigs;
}

}  // namespace hasel
