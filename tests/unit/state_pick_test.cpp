// Which ticks a StreamState subscriber is sent (service/include/hasel/service/state_pick.h).
#include "hasel/service/state_pick.h"

#include <gtest/gtest.h>

#include <vector>

namespace hasel::service {
namespace {

struct Tick {
  std::uint64_t sequence = 0;
};

template <std::size_t N>
std::vector<std::uint64_t> taken(StatePick<Tick, N>& p) {
  std::vector<std::uint64_t> out;
  for (Tick t; p.take(t);) out.push_back(t.sequence);
  return out;
}

// Regression (CI, a busy machine): reset() was answered "disarmed" and the state() right after it
// said "fault". The fan-out thread hands a round's ticks to subscribers after answering commands,
// so a subscription registered in between was sent ticks 5..9 from before its own reset. The
// floor is the newest tick published when the request arrived.
TEST(StatePick, NeverSendsATickAtOrBeforeTheNewestPublishedWhenTheRequestArrived) {
  StatePick<Tick, 32> p(1, 9);
  for (std::uint64_t s = 5; s <= 12; ++s) p.offer({s});
  EXPECT_EQ(taken(p), (std::vector<std::uint64_t>{10, 11, 12}));
}

TEST(StatePick, WithoutAFloorSendsEveryTickOffered) {
  StatePick<Tick, 32> p(1, std::nullopt);
  for (std::uint64_t s = 0; s < 3; ++s) p.offer({s});
  EXPECT_EQ(taken(p), (std::vector<std::uint64_t>{0, 1, 2}));
}

TEST(StatePick, KeepsOneTickInEveryNAfterTheFloor) {
  StatePick<Tick, 32> p(4, 2);
  for (std::uint64_t s = 0; s <= 15; ++s) p.offer({s});
  EXPECT_EQ(taken(p), (std::vector<std::uint64_t>{3, 7, 11, 15}));
}

TEST(StatePick, ASlowClientKeepsTheNewestAndTheSequenceShowsTheGap) {
  StatePick<Tick, 4> p(1, std::nullopt);
  for (std::uint64_t s = 0; s < 10; ++s) p.offer({s});
  EXPECT_EQ(p.size(), 4u);
  EXPECT_EQ(taken(p), (std::vector<std::uint64_t>{6, 7, 8, 9}));
  p.offer({10});
  EXPECT_EQ(taken(p), (std::vector<std::uint64_t>{10}));
}


TEST(StatePick, WantsSaysWhetherAnOfferWouldBeKeptWithoutTakingIt) {
  StatePick<Tick, 4> p(2, 3);
  EXPECT_FALSE(p.wants(3));  // at the floor
  EXPECT_TRUE(p.wants(4));
  EXPECT_EQ(p.size(), 0u);  // asking keeps nothing
  p.offer({4});
  EXPECT_FALSE(p.wants(5));  // one in every 2
  EXPECT_TRUE(p.wants(6));
}

}  // namespace
}  // namespace hasel::service
