// libFuzzer target for the QTM RT packet layer: arbitrary bytes through the framer, and every
// framed packet through the Data and text parsers, in both byte orders. Built only with clang
// (HASEL_FUZZ=ON: -fsanitize=fuzzer,address); scripts/test.sh runs it for a bounded time.
#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "hasel/drivers/qtm/protocol.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace hasel::drivers::qtm;
  for (ByteOrder order : {ByteOrder::kLittle, ByteOrder::kBig}) {
    // The whole input as one packet.
    DataFrame f;
    (void)parse_data(std::span<const std::uint8_t>(data, size), order, f);
    (void)text_payload(std::span<const std::uint8_t>(data, size));
    // The input as a stream, in two chunks.
    Framer fr(order);
    const std::size_t half = size / 2;
    fr.feed(std::span<const std::uint8_t>(data, half));
    std::vector<std::uint8_t> p;
    std::string err;
    for (int round = 0; round < 2; ++round) {
      while (fr.next(p, err)) {
        (void)parse_data(p, order, f);
        (void)text_payload(p);
      }
      if (!err.empty()) break;
      fr.feed(std::span<const std::uint8_t>(data + half, size - half));
    }
  }
  return 0;
}
