#include "common/h5.h"

#include <unistd.h>

#include <cstring>

#include "common/error.h"

namespace nf::h5 {

namespace {

struct Quiet {
  Quiet() { H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr); }
};
const Quiet quiet_once;

[[noreturn]] void fail(hid_t loc, const std::string& what) {
  throw Error(where(loc) + ": " + what);
}

Handle string_type() {
  Handle t(H5Tcopy(H5T_C_S1), H5Tclose);
  H5Tset_size(t, H5T_VARIABLE);
  H5Tset_cset(t, H5T_CSET_UTF8);
  return t;
}

}  // namespace

std::string where(hid_t obj) {
  char file[4096] = {0}, name[4096] = {0};
  H5Fget_name(obj, file, sizeof file);
  H5Iget_name(obj, name, sizeof name);
  return std::string(file) + ":" + name;
}

void write_atomically(const std::filesystem::path& path, const std::function<void(File&)>& write) {
  const std::filesystem::path tmp = path.string() + ".tmp-" + std::to_string(getpid());
  try {
    File f = File::create(tmp);
    write(f);
  } catch (...) {
    std::filesystem::remove(tmp);
    throw;
  }
  std::filesystem::rename(tmp, path);
}

File File::create(const std::filesystem::path& p) {
  (void)quiet_once;
  Handle fapl(H5Pcreate(H5P_FILE_ACCESS), H5Pclose);
  // The 1.10 format: required for SWMR readers of files the recorder writes.
  H5Pset_libver_bounds(fapl, H5F_LIBVER_V110, H5F_LIBVER_LATEST);
  hid_t id = H5Fcreate(p.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, fapl);
  if (id < 0) throw Error(p.string() + ": cannot create HDF5 file");
  return File{Handle(id, H5Fclose), p.string()};
}

File File::open_read(const std::filesystem::path& p) {
  (void)quiet_once;
  if (!std::filesystem::exists(p)) throw Error(p.string() + ": no such file");
  if (H5Fis_hdf5(p.c_str()) <= 0) throw Error(p.string() + ": not an HDF5 file");
  hid_t id = H5Fopen(p.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
  if (id < 0) throw Error(p.string() + ": cannot open HDF5 file (truncated or damaged?)");
  return File{Handle(id, H5Fclose), p.string()};
}

Handle create_group(hid_t loc, const std::string& name) {
  hid_t id = H5Gcreate2(loc, name.c_str(), H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT);
  if (id < 0) fail(loc, "cannot create group '" + name + "'");
  return Handle(id, H5Gclose);
}

bool exists(hid_t loc, const std::string& name) {
  return H5Lexists(loc, name.c_str(), H5P_DEFAULT) > 0;
}

Handle open_group(hid_t loc, const std::string& name) {
  if (!exists(loc, name)) fail(loc, "missing group '" + name + "'");
  hid_t id = H5Gopen2(loc, name.c_str(), H5P_DEFAULT);
  if (id < 0) fail(loc, "cannot open group '" + name + "'");
  return Handle(id, H5Gclose);
}

Handle open_dataset(hid_t loc, const std::string& name) {
  if (!exists(loc, name)) fail(loc, "missing dataset '" + name + "'");
  hid_t id = H5Dopen2(loc, name.c_str(), H5P_DEFAULT);
  if (id < 0) fail(loc, "cannot open dataset '" + name + "'");
  return Handle(id, H5Dclose);
}

static void set_attr_raw(hid_t obj, const std::string& name, hid_t type, const void* v) {
  if (H5Aexists(obj, name.c_str()) > 0) H5Adelete(obj, name.c_str());
  Handle space(H5Screate(H5S_SCALAR), H5Sclose);
  Handle a(H5Acreate2(obj, name.c_str(), type, space, H5P_DEFAULT, H5P_DEFAULT), H5Aclose);
  if (a.id() < 0 || H5Awrite(a, type, v) < 0) fail(obj, "cannot write attribute '" + name + "'");
}

void set_attr(hid_t obj, const std::string& name, const std::string& value) {
  Handle t = string_type();
  const char* p = value.c_str();
  set_attr_raw(obj, name, t, &p);
}
void set_attr(hid_t obj, const std::string& name, int64_t value) {
  set_attr_raw(obj, name, H5T_NATIVE_INT64, &value);
}
void set_attr(hid_t obj, const std::string& name, double value) {
  set_attr_raw(obj, name, H5T_NATIVE_DOUBLE, &value);
}

bool has_attr(hid_t obj, const std::string& name) { return H5Aexists(obj, name.c_str()) > 0; }

static Handle open_attr(hid_t obj, const std::string& name) {
  if (!has_attr(obj, name)) fail(obj, "missing attribute '" + name + "'");
  return Handle(H5Aopen(obj, name.c_str(), H5P_DEFAULT), H5Aclose);
}

std::string get_attr_string(hid_t obj, const std::string& name) {
  Handle a = open_attr(obj, name);
  Handle ft(H5Aget_type(a), H5Tclose);
  if (H5Tget_class(ft) != H5T_STRING) fail(obj, "attribute '" + name + "' is not a string");
  if (H5Tis_variable_str(ft) > 0) {
    Handle t = string_type();
    char* p = nullptr;
    if (H5Aread(a, t, &p) < 0) fail(obj, "cannot read attribute '" + name + "'");
    std::string s = p ? p : "";
    Handle space(H5Aget_space(a), H5Sclose);
    H5Dvlen_reclaim(t, space, H5P_DEFAULT, &p);
    return s;
  }
  const size_t n = H5Tget_size(ft);
  std::string s(n, '\0');
  if (H5Aread(a, ft, s.data()) < 0) fail(obj, "cannot read attribute '" + name + "'");
  s.resize(std::strlen(s.c_str()));
  return s;
}

int64_t get_attr_int(hid_t obj, const std::string& name) {
  Handle a = open_attr(obj, name);
  int64_t v = 0;
  if (H5Aread(a, H5T_NATIVE_INT64, &v) < 0) fail(obj, "attribute '" + name + "' is not an integer");
  return v;
}

double get_attr_double(hid_t obj, const std::string& name) {
  Handle a = open_attr(obj, name);
  double v = 0;
  if (H5Aread(a, H5T_NATIVE_DOUBLE, &v) < 0) fail(obj, "attribute '" + name + "' is not a number");
  return v;
}

std::vector<hsize_t> dims(hid_t dataset) {
  Handle space(H5Dget_space(dataset), H5Sclose);
  const int rank = H5Sget_simple_extent_ndims(space);
  if (rank < 0) fail(dataset, "cannot read dataspace");
  std::vector<hsize_t> d(static_cast<size_t>(rank));
  H5Sget_simple_extent_dims(space, d.data(), nullptr);
  return d;
}

static void write_simple(hid_t loc, const std::string& name, hid_t type,
                         const std::vector<hsize_t>& d, const void* data) {
  Handle space(H5Screate_simple(int(d.size()), d.data(), nullptr), H5Sclose);
  Handle dcpl(H5Pcreate(H5P_DATASET_CREATE), H5Pclose);
  Handle ds(H5Dcreate2(loc, name.c_str(), type, space, H5P_DEFAULT, dcpl, H5P_DEFAULT), H5Dclose);
  if (ds.id() < 0) fail(loc, "cannot create dataset '" + name + "'");
  bool empty = false;
  for (hsize_t x : d) empty |= x == 0;
  if (!empty && H5Dwrite(ds, type, H5S_ALL, H5S_ALL, H5P_DEFAULT, data) < 0) {
    fail(loc, "cannot write dataset '" + name + "'");
  }
}

void write_matrix(hid_t loc, const std::string& name, const Eigen::MatrixXd& m) {
  const Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> rm = m;
  write_simple(loc, name, H5T_NATIVE_DOUBLE, {hsize_t(m.rows()), hsize_t(m.cols())}, rm.data());
}

Eigen::MatrixXd read_matrix(hid_t loc, const std::string& name) {
  Handle ds = open_dataset(loc, name);
  const auto d = dims(ds);
  if (d.size() != 2) fail(ds, "expected a 2-d dataset, found rank " + std::to_string(d.size()));
  Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> rm(d[0], d[1]);
  if (rm.size() > 0 && H5Dread(ds, H5T_NATIVE_DOUBLE, H5S_ALL, H5S_ALL, H5P_DEFAULT, rm.data()) < 0) {
    fail(ds, "cannot read (not numeric, or the file is truncated)");
  }
  return rm;
}

void write_vector(hid_t loc, const std::string& name, const std::vector<int64_t>& v) {
  write_simple(loc, name, H5T_NATIVE_INT64, {hsize_t(v.size())}, v.data());
}

void write_vector(hid_t loc, const std::string& name, const std::vector<std::string>& v) {
  std::vector<const char*> p;
  for (const auto& s : v) p.push_back(s.c_str());
  Handle t = string_type();
  write_simple(loc, name, t, {hsize_t(v.size())}, p.data());
}

std::vector<int64_t> read_int_vector(hid_t loc, const std::string& name) {
  Handle ds = open_dataset(loc, name);
  const auto d = dims(ds);
  if (d.size() != 1) fail(ds, "expected a 1-d dataset, found rank " + std::to_string(d.size()));
  std::vector<int64_t> v(d[0]);
  if (!v.empty() && H5Dread(ds, H5T_NATIVE_INT64, H5S_ALL, H5S_ALL, H5P_DEFAULT, v.data()) < 0) {
    fail(ds, "cannot read (not integers, or the file is truncated)");
  }
  return v;
}

std::vector<std::string> read_string_vector(hid_t loc, const std::string& name) {
  Handle ds = open_dataset(loc, name);
  const auto d = dims(ds);
  if (d.size() != 1) fail(ds, "expected a 1-d dataset of strings");
  Handle t = string_type();
  std::vector<char*> p(d[0], nullptr);
  if (!p.empty() && H5Dread(ds, t, H5S_ALL, H5S_ALL, H5P_DEFAULT, p.data()) < 0) {
    fail(ds, "cannot read strings");
  }
  std::vector<std::string> out;
  for (char* s : p) out.emplace_back(s ? s : "");
  if (!p.empty()) {
    Handle space(H5Dget_space(ds), H5Sclose);
    H5Dvlen_reclaim(t, space, H5P_DEFAULT, p.data());
  }
  return out;
}

Handle create_chunked(hid_t loc, const std::string& name, hid_t type,
                      const std::vector<hsize_t>& d, const std::vector<hsize_t>& chunk,
                      int deflate_level) {
  std::vector<hsize_t> maxd = d;
  maxd[0] = H5S_UNLIMITED;
  Handle space(H5Screate_simple(int(d.size()), d.data(), maxd.data()), H5Sclose);
  Handle dcpl(H5Pcreate(H5P_DATASET_CREATE), H5Pclose);
  H5Pset_chunk(dcpl, int(chunk.size()), chunk.data());
  if (deflate_level > 0) {
    H5Pset_shuffle(dcpl);
    H5Pset_deflate(dcpl, unsigned(deflate_level));
  }
  hid_t id = H5Dcreate2(loc, name.c_str(), type, space, H5P_DEFAULT, dcpl, H5P_DEFAULT);
  if (id < 0) fail(loc, "cannot create dataset '" + name + "'");
  return Handle(id, H5Dclose);
}

static Handle row_selection(hid_t dataset, hsize_t first, hsize_t count, Handle& mem) {
  Handle space(H5Dget_space(dataset), H5Sclose);
  std::vector<hsize_t> d(static_cast<size_t>(H5Sget_simple_extent_ndims(space)));
  H5Sget_simple_extent_dims(space, d.data(), nullptr);
  if (first + count > d[0]) {
    fail(dataset, "rows " + std::to_string(first) + ".." + std::to_string(first + count) +
                      " outside its " + std::to_string(d[0]) + " rows");
  }
  std::vector<hsize_t> start(d.size(), 0), cnt = d;
  start[0] = first, cnt[0] = count;
  H5Sselect_hyperslab(space, H5S_SELECT_SET, start.data(), nullptr, cnt.data(), nullptr);
  mem = Handle(H5Screate_simple(int(cnt.size()), cnt.data(), nullptr), H5Sclose);
  return space;
}

void write_rows(hid_t dataset, hid_t mem_type, hsize_t first, hsize_t count, const void* data) {
  Handle space(H5Dget_space(dataset), H5Sclose);
  std::vector<hsize_t> d(static_cast<size_t>(H5Sget_simple_extent_ndims(space)));
  H5Sget_simple_extent_dims(space, d.data(), nullptr);
  if (first + count > d[0]) {
    d[0] = first + count;
    if (H5Dset_extent(dataset, d.data()) < 0) fail(dataset, "cannot extend");
  }
  Handle mem;
  Handle file_space = row_selection(dataset, first, count, mem);
  if (H5Dwrite(dataset, mem_type, mem, file_space, H5P_DEFAULT, data) < 0) {
    fail(dataset, "cannot write rows (disk full?)");
  }
}

void read_rows(hid_t dataset, hid_t mem_type, hsize_t first, hsize_t count, void* data) {
  Handle mem;
  Handle file_space = row_selection(dataset, first, count, mem);
  if (H5Dread(dataset, mem_type, mem, file_space, H5P_DEFAULT, data) < 0) {
    fail(dataset, "cannot read rows " + std::to_string(first) + ".." +
                      std::to_string(first + count) + " (truncated or damaged file?)");
  }
}

}  // namespace nf::h5
