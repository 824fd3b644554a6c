#include "drivers/force/netft_rdt.h"

#include <charconv>
#include <cmath>
#include <string>

#include "drivers/force/byte_order.h"
#include "common/error.h"

namespace nf::force::netft {

std::array<uint8_t, kRequestSize> encode_request(const Request& r) noexcept {
  std::array<uint8_t, kRequestSize> b{};
  put_be16(b.data(), r.header);
  put_be16(b.data() + 2, static_cast<uint16_t>(r.command));
  put_be32(b.data() + 4, r.sample_count);
  return b;
}

std::optional<Request> decode_request(const uint8_t* p, size_t n) noexcept {
  if (n != kRequestSize || get_be16(p) != kRequestHeader) return std::nullopt;
  return Request{kRequestHeader, static_cast<Command>(get_be16(p + 2)), get_be32(p + 4)};
}

void encode_record(const Record& r, uint8_t* out) noexcept {
  put_be32(out, r.rdt_sequence);
  put_be32(out + 4, r.ft_sequence);
  put_be32(out + 8, r.status);
  for (size_t i = 0; i < 6; ++i) put_be32(out + 12 + 4 * i, static_cast<uint32_t>(r.counts[i]));
}

std::optional<Record> decode_record(const uint8_t* p, size_t n) noexcept {
  if (n != kRecordSize) return std::nullopt;
  Record r;
  r.rdt_sequence = get_be32(p);
  r.ft_sequence = get_be32(p + 4);
  r.status = get_be32(p + 8);
  for (size_t i = 0; i < 6; ++i) r.counts[i] = static_cast<int32_t>(get_be32(p + 12 + 4 * i));
  return r;
}

Wrench to_wrench(const Record& r, const Scaling& s) noexcept {
  Wrench w{};
  const double kf = s.force_to_n / s.counts_per_force;
  const double kt = s.torque_to_nm / s.counts_per_torque;
  for (size_t i = 0; i < 3; ++i) w[i] = r.counts[i] * kf;
  for (size_t i = 3; i < 6; ++i) w[i] = r.counts[i] * kt;
  return w;
}

std::optional<double> force_unit_to_n(std::string_view u) noexcept {
  if (u == "N") return 1.0;
  if (u == "kN") return 1000.0;
  if (u == "lbf") return 4.4482216152605;
  if (u == "kgf") return 9.80665;
  if (u == "gf") return 9.80665e-3;
  return std::nullopt;
}

std::optional<double> torque_unit_to_nm(std::string_view u) noexcept {
  if (u == "Nm" || u == "N-m") return 1.0;
  if (u == "Nmm" || u == "N-mm") return 1e-3;
  if (u == "kNm" || u == "kN-m") return 1000.0;
  if (u == "lbfin" || u == "lbf-in") return 0.1129848290276167;
  if (u == "lbfft" || u == "lbf-ft") return 1.3558179483314004;
  if (u == "kgfcm" || u == "kgf-cm") return 0.0980665;
  return std::nullopt;
}

namespace {

// Text between <tag> and </tag>, trimmed; nullopt when absent.
std::optional<std::string_view> element(std::string_view xml, std::string_view tag) {
  const std::string open = "<" + std::string(tag) + ">";
  const std::string close = "</" + std::string(tag) + ">";
  const size_t a = xml.find(open);
  if (a == std::string_view::npos) return std::nullopt;
  const size_t b = xml.find(close, a + open.size());
  if (b == std::string_view::npos) return std::nullopt;
  std::string_view v = xml.substr(a + open.size(), b - a - open.size());
  while (!v.empty() && (v.front() == ' ' || v.front() == '\n' || v.front() == '\r' || v.front() == '\t'))
    v.remove_prefix(1);
  while (!v.empty() && (v.back() == ' ' || v.back() == '\n' || v.back() == '\r' || v.back() == '\t'))
    v.remove_suffix(1);
  return v;
}

double counts(std::string_view xml, std::string_view tag) {
  const auto v = element(xml, tag);
  if (!v) throw Error("netftapi2.xml: no <" + std::string(tag) + "> element");
  double d = 0;
  const auto [ptr, ec] = std::from_chars(v->data(), v->data() + v->size(), d);
  if (ec != std::errc{} || ptr != v->data() + v->size() || !std::isfinite(d) || d <= 0)
    throw Error("netftapi2.xml: <" + std::string(tag) + "> = \"" + std::string(*v) +
                "\": expected a positive number of counts per unit");
  return d;
}

}  // namespace

Scaling parse_netftapi2_xml(std::string_view xml) {
  Scaling s;
  s.counts_per_force = counts(xml, "cfgcpf");
  s.counts_per_torque = counts(xml, "cfgcpt");
  if (const auto fu = element(xml, "cfgfu")) {
    const auto k = force_unit_to_n(*fu);
    if (!k) throw Error("netftapi2.xml: <cfgfu> = \"" + std::string(*fu) + "\": unknown force unit");
    s.force_to_n = *k;
  }
  if (const auto tu = element(xml, "cfgtu")) {
    const auto k = torque_unit_to_nm(*tu);
    if (!k) throw Error("netftapi2.xml: <cfgtu> = \"" + std::string(*tu) + "\": unknown torque unit");
    s.torque_to_nm = *k;
  }
  return s;
}

}  // namespace nf::force::netft
