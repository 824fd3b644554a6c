#include "common/h5.h"

#include <sys/mman.h>
#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <mutex>

#include "common/error.h"
#include "common/output_files.h"

namespace nf::h5 {

namespace {

// libhdf5 prints its error stack ("HDF5-DIAG ...") on stderr unless told not to, and in
// this thread-safe build (Debian's) that setting is per thread: every thread that calls in
// (registration workers read frames) switches it off first. Our messages replace it.
void quiet() {
  thread_local bool done = false;
  if (!done) H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr), done = true;
}
struct QuietMain {
  QuietMain() { quiet(); }
};
const QuietMain quiet_main;

[[noreturn]] void fail(hid_t loc, const std::string& what) {
  quiet();
  throw Error(where(loc) + ": " + what);
}

Handle string_type() {
  Handle t(H5Tcopy(H5T_C_S1), H5Tclose);
  H5Tset_size(t, H5T_VARIABLE);
  H5Tset_cset(t, H5T_CSET_UTF8);
  return t;
}

// Jenkins' lookup3 hash ("hashlittle", byte-wise), the checksum of HDF5 metadata.
uint32_t lookup3(const unsigned char* k, size_t length, uint32_t initval) {
  auto rot = [](uint32_t x, int r) { return (x << r) | (x >> (32 - r)); };
  uint32_t a, b, c;
  a = b = c = 0xdeadbeefu + uint32_t(length) + initval;
  auto word = [&](size_t i) {
    return uint32_t(k[i]) | uint32_t(k[i + 1]) << 8 | uint32_t(k[i + 2]) << 16 | uint32_t(k[i + 3]) << 24;
  };
  while (length > 12) {
    a += word(0), b += word(4), c += word(8);
    a -= c, a ^= rot(c, 4), c += b;
    b -= a, b ^= rot(a, 6), a += c;
    c -= b, c ^= rot(b, 8), b += a;
    a -= c, a ^= rot(c, 16), c += b;
    b -= a, b ^= rot(a, 19), a += c;
    c -= b, c ^= rot(b, 4), b += a;
    length -= 12, k += 12;
  }
  if (length == 0) return c;
  uint32_t tail[3] = {0, 0, 0};
  for (size_t i = 0; i < length; ++i) tail[i / 4] += uint32_t(k[i]) << (8 * (i % 4));
  a += tail[0], b += tail[1], c += tail[2];
  c ^= b, c -= rot(b, 14);
  a ^= c, a -= rot(c, 11);
  b ^= a, b -= rot(a, 25);
  c ^= b, c -= rot(b, 16);
  a ^= c, a -= rot(c, 4);
  b ^= a, b -= rot(a, 14);
  c ^= b, c -= rot(b, 24);
  return c;
}

// libhdf5 1.10.8's H5Fget_file_image clears the superblock's "open for writing" flag in the
// image but leaves the checksum computed with it set, so the image would not open. Superblock
// versions 2 and 3: 12 bytes, four addresses, then the checksum of all that.
void fix_superblock_checksum(std::vector<char>& image) {
  auto* b = reinterpret_cast<unsigned char*>(image.data());
  if (image.size() < 12 || b[8] < 2) return;
  const size_t n = 12 + 4 * size_t(b[9]);
  if (image.size() < n + 4) return;
  const uint32_t sum = lookup3(b, n, 0);
  for (int i = 0; i < 4; ++i) b[n + size_t(i)] = static_cast<unsigned char>(sum >> (8 * i));
}

}  // namespace

std::string where(hid_t obj) {
  quiet();
  char file[4096] = {0}, name[4096] = {0};
  H5Fget_name(obj, file, sizeof file);
  H5Iget_name(obj, name, sizeof name);
  return std::string(file) + ":" + name;
}

void write_atomically(const std::filesystem::path& path, const std::function<void(File&)>& write, Build how) {
  quiet();
  out::check_output_file(path);
  out::TempPath tmp(path, out::TempPath::Kind::file);
  try {
    if (how == Build::in_memory) {
      // libhdf5 never touches the disk: a full disk is an error of our own checked write,
      // never a failed flush inside the library.
      std::vector<char> image;
      {
        File f = File::create_in_memory(tmp.path());
        write(f);
        if (H5Fflush(f, H5F_SCOPE_LOCAL) < 0) throw Error(tmp.path().string() + ": cannot complete the file");
        const ssize_t n = H5Fget_file_image(f, nullptr, 0);
        if (n > 0) image.resize(size_t(n));
        if (n <= 0 || H5Fget_file_image(f, image.data(), image.size()) != n) {
          throw Error(tmp.path().string() + ": cannot complete the file");
        }
      }
      fix_superblock_checksum(image);
      out::write_file(tmp.path(), image.data(), image.size());
    } else {
      File f = File::create(tmp.path());
      try {
        write(f);
        f.close();
      } catch (...) {
        f.abandon();
        throw;
      }
    }
  } catch (const Error& e) {
    throw Error(tmp.name_target(e.what()));
  }
  tmp.commit();
}

File File::create_in_memory(const std::filesystem::path& p) {
  quiet();
  Handle fapl(H5Pcreate(H5P_FILE_ACCESS), H5Pclose);
  H5Pset_libver_bounds(fapl, H5F_LIBVER_V110, H5F_LIBVER_LATEST);
  H5Pset_fapl_core(fapl, size_t{1} << 20, 0);  // grows by 1 MiB; no backing file
  hid_t id = H5Fcreate(p.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, fapl);
  if (id < 0) throw Error(p.string() + ": cannot create HDF5 file in memory");
  return File{Handle(id, H5Fclose), p.string()};
}

File File::create(const std::filesystem::path& p) {
  quiet();
  Handle fapl(H5Pcreate(H5P_FILE_ACCESS), H5Pclose);
  // The 1.10 format: required for SWMR readers of files the recorder writes.
  H5Pset_libver_bounds(fapl, H5F_LIBVER_V110, H5F_LIBVER_LATEST);
  hid_t id = H5Fcreate(p.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, fapl);
  if (id < 0) throw Error(p.string() + ": cannot create HDF5 file");
  return File{Handle(id, H5Fclose), p.string()};
}

void File::close() {
  quiet();
  if (h.id() < 0) return;
  // A failed flush (a full disk) leaves the file open for abandon().
  if (H5Fflush(h, H5F_SCOPE_LOCAL) < 0) throw Error(path + ": cannot write (disk full?)");
  const hid_t id = h.release();
  if (H5Fclose(id) < 0) {
    h = Handle(id, H5Fclose);  // still open in the library: for abandon()
    throw Error(path + ": cannot write (disk full?)");
  }
}

void File::abandon() {
  quiet();
  if (h.id() < 0) return;
  // On a full disk closing fails (it flushes what the library holds), the file stays open
  // inside libhdf5, and closing it at exit crashes (H5F__close_cb from H5_term_library).
  // The file is being thrown away: point its descriptor at an anonymous in-memory file, so
  // the pending writes succeed and the close completes, then close every id still open in it.
  void* vfd = nullptr;
  if (H5Fget_vfd_handle(h, H5P_DEFAULT, &vfd) >= 0 && vfd != nullptr) {
    const int fd = *static_cast<int*>(vfd);
    const int mem = memfd_create("nailforce-abandoned-h5", MFD_CLOEXEC);
    if (mem >= 0 && dup2(mem, fd) >= 0) {
      ::close(mem);
    } else {
      if (mem >= 0) ::close(mem);
      if (ftruncate(fd, 0) != 0) {
        // nothing more to try; the close below may fail as before
      }
    }
  }
  const unsigned kinds = H5F_OBJ_DATASET | H5F_OBJ_GROUP | H5F_OBJ_DATATYPE | H5F_OBJ_ATTR | H5F_OBJ_LOCAL;
  const ssize_t n = H5Fget_obj_count(h, kinds);
  if (n > 0) {
    std::vector<hid_t> ids(static_cast<size_t>(n));
    const ssize_t got = H5Fget_obj_ids(h, kinds, ids.size(), ids.data());
    for (ssize_t i = 0; i < got; ++i) {
      const hid_t id = ids[size_t(i)];
      switch (H5Iget_type(id)) {
        case H5I_DATASET: H5Dclose(id); break;
        case H5I_GROUP: H5Gclose(id); break;
        case H5I_DATATYPE: H5Tclose(id); break;
        case H5I_ATTR: H5Aclose(id); break;
        default: break;
      }
    }
  }
  const hid_t id = h.release();
  if (H5Fclose(id) < 0) {
    // libhdf5 1.10.8 cannot close a file after a failed flush ("slist already enabled?"),
    // and its clean-up at exit then crashes closing it. Leave at exit without that clean-up.
    static std::once_flag once;
    std::call_once(once, [] {
      on_exit([](int status, void*) {
        std::fflush(nullptr);
        _exit(status);
      }, nullptr);
    });
  }
}

bool left_open_for_writing(const std::filesystem::path& p) {
  // Superblock versions 2 and 3 (the 1.10 format we write): signature (8 bytes), version,
  // size of offsets, size of lengths, file consistency flags (bit 0: open for writing,
  // bit 2: open for SWMR writing).
  unsigned char b[12] = {};
  FILE* f = std::fopen(p.c_str(), "rb");
  if (!f) return false;
  const size_t n = std::fread(b, 1, sizeof b, f);
  std::fclose(f);
  static const unsigned char sig[8] = {0x89, 'H', 'D', 'F', '\r', '\n', 0x1a, '\n'};
  return n == sizeof b && std::memcmp(b, sig, 8) == 0 && b[8] >= 2 && (b[11] & 0x05) != 0;
}

File File::open_read(const std::filesystem::path& p) {
  quiet();
  if (!std::filesystem::exists(p)) throw Error(p.string() + ": no such file");
  if (H5Fis_hdf5(p.c_str()) <= 0) throw Error(p.string() + ": not an HDF5 file");
  hid_t id = H5Fopen(p.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
  if (id < 0 && left_open_for_writing(p)) {
    // Left open by a writer (a recorder killed with SIGKILL): a SWMR reader may open it and
    // sees what the writer's last flush made durable.
    id = H5Fopen(p.c_str(), H5F_ACC_RDONLY | H5F_ACC_SWMR_READ, H5P_DEFAULT);
    if (id < 0) {
      throw Error(p.string() + ": was not closed by the program that wrote it (the recorder was killed?) "
                  "and cannot be opened as it is; run `h5clear -s " + p.string() +
                  "` to mark it closed, then retry");
    }
  }
  if (id < 0) throw Error(p.string() + ": cannot open HDF5 file (truncated or damaged?)");
  return File{Handle(id, H5Fclose), p.string()};
}

Handle create_group(hid_t loc, const std::string& name) {
  quiet();
  hid_t id = H5Gcreate2(loc, name.c_str(), H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT);
  if (id < 0) fail(loc, "cannot create group '" + name + "'");
  return Handle(id, H5Gclose);
}

bool exists(hid_t loc, const std::string& name) {
  quiet();
  return H5Lexists(loc, name.c_str(), H5P_DEFAULT) > 0;
}

Handle open_group(hid_t loc, const std::string& name) {
  quiet();
  if (!exists(loc, name)) fail(loc, "missing group '" + name + "'");
  hid_t id = H5Gopen2(loc, name.c_str(), H5P_DEFAULT);
  if (id < 0) fail(loc, "cannot open group '" + name + "'");
  return Handle(id, H5Gclose);
}

Handle open_dataset(hid_t loc, const std::string& name) {
  quiet();
  if (!exists(loc, name)) fail(loc, "missing dataset '" + name + "'");
  hid_t id = H5Dopen2(loc, name.c_str(), H5P_DEFAULT);
  if (id < 0) fail(loc, "cannot open dataset '" + name + "'");
  return Handle(id, H5Dclose);
}

static void set_attr_raw(hid_t obj, const std::string& name, hid_t type, const void* v) {
  quiet();
  if (H5Aexists(obj, name.c_str()) > 0) H5Adelete(obj, name.c_str());
  Handle space(H5Screate(H5S_SCALAR), H5Sclose);
  Handle a(H5Acreate2(obj, name.c_str(), type, space, H5P_DEFAULT, H5P_DEFAULT), H5Aclose);
  if (a.id() < 0 || H5Awrite(a, type, v) < 0) fail(obj, "cannot write attribute '" + name + "'");
}

void set_attr(hid_t obj, const std::string& name, const std::string& value) {
  quiet();
  Handle t = string_type();
  const char* p = value.c_str();
  set_attr_raw(obj, name, t, &p);
}
void set_attr(hid_t obj, const std::string& name, int64_t value) {
  quiet();
  set_attr_raw(obj, name, H5T_NATIVE_INT64, &value);
}
void set_attr(hid_t obj, const std::string& name, double value) {
  quiet();
  set_attr_raw(obj, name, H5T_NATIVE_DOUBLE, &value);
}

bool has_attr(hid_t obj, const std::string& name) { return H5Aexists(obj, name.c_str()) > 0; }

static Handle open_attr(hid_t obj, const std::string& name) {
  quiet();
  if (!has_attr(obj, name)) fail(obj, "missing attribute '" + name + "'");
  return Handle(H5Aopen(obj, name.c_str(), H5P_DEFAULT), H5Aclose);
}

std::string get_attr_string(hid_t obj, const std::string& name) {
  quiet();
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
  quiet();
  Handle a = open_attr(obj, name);
  int64_t v = 0;
  if (H5Aread(a, H5T_NATIVE_INT64, &v) < 0) fail(obj, "attribute '" + name + "' is not an integer");
  return v;
}

double get_attr_double(hid_t obj, const std::string& name) {
  quiet();
  Handle a = open_attr(obj, name);
  double v = 0;
  if (H5Aread(a, H5T_NATIVE_DOUBLE, &v) < 0) fail(obj, "attribute '" + name + "' is not a number");
  return v;
}

std::vector<hsize_t> dims(hid_t dataset) {
  quiet();
  Handle space(H5Dget_space(dataset), H5Sclose);
  const int rank = H5Sget_simple_extent_ndims(space);
  if (rank < 0) fail(dataset, "cannot read dataspace");
  std::vector<hsize_t> d(static_cast<size_t>(rank));
  H5Sget_simple_extent_dims(space, d.data(), nullptr);
  return d;
}

static void write_simple(hid_t loc, const std::string& name, hid_t type,
                         const std::vector<hsize_t>& d, const void* data) {
  quiet();
  Handle space(H5Screate_simple(int(d.size()), d.data(), nullptr), H5Sclose);
  Handle dcpl(H5Pcreate(H5P_DATASET_CREATE), H5Pclose);
  Handle ds(H5Dcreate2(loc, name.c_str(), type, space, H5P_DEFAULT, dcpl, H5P_DEFAULT), H5Dclose);
  if (ds.id() < 0) fail(loc, "cannot create dataset '" + name + "'");
  bool empty = false;
  for (hsize_t x : d) empty |= x == 0;
  if (!empty && H5Dwrite(ds, type, H5S_ALL, H5S_ALL, H5P_DEFAULT, data) < 0) {
    fail(loc, "cannot write dataset '" + name + "' (disk full?)");
  }
}

void write_matrix(hid_t loc, const std::string& name, const Eigen::MatrixXd& m) {
  quiet();
  const Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> rm = m;
  write_simple(loc, name, H5T_NATIVE_DOUBLE, {hsize_t(m.rows()), hsize_t(m.cols())}, rm.data());
}

Eigen::MatrixXd read_matrix(hid_t loc, const std::string& name) {
  quiet();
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
  quiet();
  write_simple(loc, name, H5T_NATIVE_INT64, {hsize_t(v.size())}, v.data());
}

void write_vector(hid_t loc, const std::string& name, const std::vector<std::string>& v) {
  quiet();
  std::vector<const char*> p;
  for (const auto& s : v) p.push_back(s.c_str());
  Handle t = string_type();
  write_simple(loc, name, t, {hsize_t(v.size())}, p.data());
}

std::vector<int64_t> read_int_vector(hid_t loc, const std::string& name) {
  quiet();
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
  quiet();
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
  quiet();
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
  quiet();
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
  quiet();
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
  quiet();
  Handle mem;
  Handle file_space = row_selection(dataset, first, count, mem);
  if (H5Dread(dataset, mem_type, mem, file_space, H5P_DEFAULT, data) < 0) {
    fail(dataset, "cannot read rows " + std::to_string(first) + ".." +
                      std::to_string(first + count) + " (truncated or damaged file?)");
  }
}

}  // namespace nf::h5
