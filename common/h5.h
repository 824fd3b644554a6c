#pragma once
// Thin RAII layer over the HDF5 C API, shared by model files and session files.
// Every failure throws nf::Error naming the file and the object. HDF5's own error
// printing is switched off; our messages replace it.
#include <hdf5.h>

#include <cstdint>
#include <filesystem>
#include <functional>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include <Eigen/Core>

namespace nf::h5 {

class Handle {
 public:
  Handle() = default;
  Handle(hid_t id, herr_t (*close)(hid_t)) : id_(id), close_(close) {}
  Handle(Handle&& o) noexcept : id_(std::exchange(o.id_, -1)), close_(o.close_) {}
  Handle& operator=(Handle&& o) noexcept {
    if (this != &o) reset(), id_ = std::exchange(o.id_, -1), close_ = o.close_;
    return *this;
  }
  Handle(const Handle&) = delete;
  Handle& operator=(const Handle&) = delete;
  ~Handle() { reset(); }
  hid_t id() const { return id_; }
  operator hid_t() const { return id_; }
  void reset() {
    if (id_ >= 0 && close_) close_(id_);
    id_ = -1;
  }
  // Gives up ownership without closing.
  hid_t release() { return std::exchange(id_, -1); }

 private:
  hid_t id_ = -1;
  herr_t (*close_)(hid_t) = nullptr;
};

// A file plus its path, for error messages.
struct File {
  Handle h;
  std::string path;
  static File create(const std::filesystem::path& p);     // truncates
  static File create_in_memory(const std::filesystem::path& p);  // the core driver, no file
  // Read-only. A file a writer left open (a recorder killed with SIGKILL: the superblock
  // still says "open for SWMR writing") is opened as a SWMR reader, which reads what its
  // last flush made durable; one that cannot be opened even so is named with `h5clear -s`.
  static File open_read(const std::filesystem::path& p);
  // Flushes and closes; throws nf::Error naming the file if that fails (a full disk), and
  // the file stays open for abandon().
  void close();
  // For a file being thrown away after a failed write: points its descriptor at memory so
  // pending writes succeed, and closes every id still open in it, so that nothing is left
  // for libhdf5's exit (and if libhdf5 cannot close it even so, skips that exit clean-up).
  void abandon();
  operator hid_t() const { return h.id(); }
};

// Writes PATH by `write` on a new file "PATH.tmp-<pid>" that is closed and then renamed
// into place, so a reader never sees a half-written file; on any exception, and on
// SIGINT/SIGTERM in programs that ask for it (common/output_files.h), the temporary is
// removed, and the error passes on as an nf::Error naming PATH (not the temporary).
// in_memory (model and atlas files): libhdf5 builds the file in memory and we write its image
// with every write checked, so a full disk can never fail a flush inside the library (after
// which libhdf5 1.10.8 can neither close the file nor exit without crashing). on_disk
// (sessions, too large for memory): written in place; after a failure the file is
// abandon()ed.
enum class Build { in_memory, on_disk };
void write_atomically(const std::filesystem::path& path, const std::function<void(File&)>& write,
                      Build how = Build::in_memory);

// Whether the superblock of `p` says a writer still has it open (its file-consistency
// flags; a recorder that was killed leaves them set).
bool left_open_for_writing(const std::filesystem::path& p);

std::string where(hid_t obj);  // "file.h5:/group/name" for messages

Handle create_group(hid_t loc, const std::string& name);
Handle open_group(hid_t loc, const std::string& name);  // throws if absent
bool exists(hid_t loc, const std::string& name);
Handle open_dataset(hid_t loc, const std::string& name);

void set_attr(hid_t obj, const std::string& name, const std::string& value);
void set_attr(hid_t obj, const std::string& name, int64_t value);
void set_attr(hid_t obj, const std::string& name, double value);
bool has_attr(hid_t obj, const std::string& name);
std::string get_attr_string(hid_t obj, const std::string& name);  // throws if absent
int64_t get_attr_int(hid_t obj, const std::string& name);
double get_attr_double(hid_t obj, const std::string& name);

// Dense row-major datasets of doubles / int64. Matrices are written as rows×cols.
void write_matrix(hid_t loc, const std::string& name, const Eigen::MatrixXd& m);
Eigen::MatrixXd read_matrix(hid_t loc, const std::string& name);
void write_vector(hid_t loc, const std::string& name, const std::vector<int64_t>& v);
void write_vector(hid_t loc, const std::string& name, const std::vector<std::string>& v);
std::vector<int64_t> read_int_vector(hid_t loc, const std::string& name);
std::vector<std::string> read_string_vector(hid_t loc, const std::string& name);

// The dataset's dimensions.
std::vector<hsize_t> dims(hid_t dataset);

// A chunked, extendible (first dimension unlimited), optionally compressed dataset.
Handle create_chunked(hid_t loc, const std::string& name, hid_t type,
                      const std::vector<hsize_t>& dims, const std::vector<hsize_t>& chunk,
                      int deflate_level);

// Writes / reads `count` rows starting at row `first` of an N-d dataset whose rows are
// dims[1..] elements of `mem_type`.
void write_rows(hid_t dataset, hid_t mem_type, hsize_t first, hsize_t count, const void* data);
void read_rows(hid_t dataset, hid_t mem_type, hsize_t first, hsize_t count, void* data);

}  // namespace nf::h5
