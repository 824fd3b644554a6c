// Net F/T RDT: records and requests from the wire, and the netftapi2.xml the driver
// fetches over HTTP at start. Inputs: the first byte picks the parser.
#include <string_view>

#include "drivers/force/netft_rdt.h"
#include "common/error.h"
#include "tests/fuzz/fuzz_target.h"

using namespace nf::force::netft;

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size == 0) return 0;
  const uint8_t* p = data + 1;
  const size_t n = size - 1;
  switch (data[0] % 3) {
    case 0:
      if (auto r = decode_record(p, n)) {
        Scaling s;
        (void)to_wrench(*r, s);
        uint8_t out[kRecordSize];
        encode_record(*r, out);
        // A decoded record re-encodes to the same bytes.
        if (n >= kRecordSize && !std::equal(out, out + kRecordSize, p)) __builtin_trap();
      }
      break;
    case 1:
      if (auto q = decode_request(p, n)) (void)encode_request(*q);
      break;
    default:
      try {
        const Scaling s = parse_netftapi2_xml(std::string_view(reinterpret_cast<const char*>(p), n));
        (void)s;
      } catch (const nf::Error&) {
      }
  }
  return 0;
}
