// The fan-out encodes each tick once for every state subscriber (EncodedTicks, grpc_service.h;
// issue 14, item 4).
#include <gtest/gtest.h>

#include <vector>

#include "hasel/service/grpc_service.h"

namespace hasel::service {
namespace {

namespace pb = hasel::shoulder::v1;

pb::RigState parsed(const grpc::ByteBuffer& b) {
  grpc::ByteBuffer copy(b);
  pb::RigState m;
  EXPECT_TRUE(grpc::SerializationTraits<pb::RigState>::Deserialize(&copy, &m).ok());
  return m;
}

TEST(EncodedTicks, EncodesEachTickOnceHoweverManySubscribersAskAndTheBytesAreTheTick) {
  std::vector<StateSample> ticks(3);
  for (std::size_t i = 0; i < ticks.size(); ++i) {
    ticks[i].sequence = 10 + i;
    ticks[i].t_s = 0.005 * static_cast<double>(10 + i);
    ticks[i].commanded_kV[2] = 1.5 + static_cast<double>(i);
  }
  EncodedTicks e;
  e.reset(&ticks);
  ASSERT_EQ(e.size(), 3u);
  for (int subscriber = 0; subscriber < 32; ++subscriber)
    for (std::size_t i = 0; i < ticks.size(); ++i) {
      const auto m = parsed(e.bytes(i));
      EXPECT_EQ(m.sequence(), ticks[i].sequence);
      EXPECT_DOUBLE_EQ(m.t_s(), ticks[i].t_s);
      ASSERT_EQ(m.commanded_kv_size(), 4);
      EXPECT_DOUBLE_EQ(m.commanded_kv(2), ticks[i].commanded_kV[2]);
    }
  EXPECT_EQ(e.encodings(), 3u) << "32 subscribers asked for 3 ticks";
  // A subscriber's copy outlives the round: the next round's bytes are new buffers.
  const grpc::ByteBuffer kept = e.bytes(1);
  std::vector<StateSample> next(1);
  next[0].sequence = 99;
  e.reset(&next);
  EXPECT_EQ(parsed(e.bytes(0)).sequence(), 99u);
  EXPECT_EQ(parsed(kept).sequence(), 11u);
  EXPECT_EQ(e.encodings(), 4u);
}

TEST(EncodedTicks, ATickNobodyAsksForIsNeverEncoded) {
  std::vector<StateSample> ticks(200);
  EncodedTicks e;
  e.reset(&ticks);
  (void)e.bytes(199);  // a 1 Hz subscriber on the 200 Hz loop
  EXPECT_EQ(e.encodings(), 1u);
}

}  // namespace
}  // namespace hasel::service
