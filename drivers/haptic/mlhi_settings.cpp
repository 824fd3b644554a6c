#include "drivers/haptic/mlhi_settings.h"

#include "common/settings.h"

namespace nf::haptic {

MlhiSettings parse_mlhi_settings(const toml::table& t, const std::string& prefix) {
  Settings tb(t, prefix);
  MlhiSettings s;
  s.address = tb.string("address", "");
  if (s.address.empty()) tb.refuse("address", "the Maglev controller's address, e.g. \"192.168.0.3\" (required)");

  const char* axes_expected = "an array of 3 distinct axes with signs, e.g. [\"+x\", \"-y\", \"-z\"]";
  if (const toml::node* n = tb.raw("axes")) {
    if (!n->is_array() || n->as_array()->size() != 3) tb.refuse("axes", axes_expected);
    bool seen[3] = {false, false, false};
    for (size_t i = 0; i < 3; ++i) {
      const auto v = (*n->as_array())[i].value_exact<std::string>();
      if (!v || v->size() != 2 || ((*v)[0] != '+' && (*v)[0] != '-') || (*v)[1] < 'x' || (*v)[1] > 'z')
        tb.refuse("axes", axes_expected);
      const int idx = (*v)[1] - 'x';
      if (seen[idx]) tb.refuse("axes", axes_expected);
      seen[idx] = true;
      s.axes.index[i] = idx;
      s.axes.sign[i] = (*v)[0] == '-' ? -1.0 : 1.0;
    }
  }
  s.position_unit_m = tb.number("position_unit_m", 0, 0, 1);
  if (!(s.position_unit_m > 0))
    tb.refuse("position_unit_m", "metres per position unit of the SDK, e.g. 1 or 0.001 (required; check the SDK manual)");
  s.force_limit_n = tb.vec3("force_limit_n", s.force_limit_n, 0.1, 200);
  tb.finish();
  return s;
}

}  // namespace nf::haptic
