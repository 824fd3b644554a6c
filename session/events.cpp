#include "session/events.h"

#include <algorithm>
#include <cstring>

#include "common/error.h"
#include "session/format.h"
#include "session/session_file.h"

namespace nf::session {

h5::Handle event_json_type() {
  h5::Handle t(H5Tcopy(H5T_C_S1), H5Tclose);
  H5Tset_size(t, format::kEventBytes);
  H5Tset_strpad(t, H5T_STR_NULLPAD);
  H5Tset_cset(t, H5T_CSET_UTF8);
  return t;
}

void write_event_row(hid_t t_ds, hid_t json_ds, hid_t json_type, uint64_t row, int64_t t_ns, std::string_view json) {
  char buf[format::kEventBytes] = {};
  std::memcpy(buf, json.data(), std::min(json.size(), format::kEventBytes - 1));
  h5::write_rows(t_ds, H5T_NATIVE_INT64, row, 1, &t_ns);
  h5::write_rows(json_ds, json_type, row, 1, buf);
}

std::vector<Event> read_events(const h5::File& f) {
  std::vector<Event> out;
  const auto& t_spec = format::kDatasets[format::kEventT];
  const auto& j_spec = format::kDatasets[format::kEventJson];
  if (!h5::exists(f, "events")) return out;
  h5::Handle t_ds = h5::open_dataset(f, t_spec.path);
  h5::Handle j_ds = h5::open_dataset(f, j_spec.path);
  const auto td = h5::dims(t_ds), jd = h5::dims(j_ds);
  if (td.size() != 1 || jd.size() != 1)
    throw Error(f.path + ": /" + t_spec.path + " and /" + j_spec.path + " must be 1-d (one row per event)");
  const size_t rows = size_t(std::min(td[0], jd[0]));
  if (rows == 0) return out;
  // In the file's own string size (kEventBytes as written; read whatever it is).
  h5::Handle ft(H5Dget_type(j_ds), H5Tclose);
  if (ft.id() < 0 || H5Tget_class(ft) != H5T_STRING || H5Tis_variable_str(ft) > 0)
    throw Error(f.path + ": /" + j_spec.path + " is not fixed-length strings");
  const size_t sz = H5Tget_size(ft);
  if (sz == 0 || sz > (size_t(1) << 20)) throw Error(f.path + ": /" + j_spec.path + ": strings of " + std::to_string(sz) + " bytes");
  h5::Handle mt(H5Tcopy(H5T_C_S1), H5Tclose);
  H5Tset_size(mt, sz);
  H5Tset_strpad(mt, H5T_STR_NULLPAD);
  H5Tset_cset(mt, H5Tget_cset(ft));
  std::vector<int64_t> t(rows);
  std::vector<char> buf(rows * sz, 0);
  h5::read_rows(t_ds, H5T_NATIVE_INT64, 0, rows, t.data());
  h5::read_rows(j_ds, mt, 0, rows, buf.data());
  out.reserve(rows);
  for (size_t i = 0; i < rows; ++i) {
    const char* s = buf.data() + i * sz;
    out.push_back({t[i], std::string(s, strnlen(s, sz))});
  }
  return out;
}

std::vector<Event> read_events(const std::filesystem::path& file) {
  const h5::File f = open_session_file(file);
  check_format(f);
  return read_events(f);
}

}  // namespace nf::session
