#include "daemon/runtime/model_slot.h"

#include <mutex>

#include "daemon/runtime/file_probe.h"

namespace nf::rt {

namespace {
// HDF5 calls of this process outside the recorder thread are serialised here.
std::mutex g_load_mu;
}  // namespace

nlohmann::json LoadedModel::info() const {
  const auto& p = file.provenance;
  return {{"id", id},
          {"path", path.string()},
          {"method", file.method},
          {"subject", p.value("subject", "")},
          {"rows", file.model.rows},
          {"cols", file.model.cols},
          {"fz_range_n", {fz_lo_n, fz_hi_n}}};
}

std::shared_ptr<const LoadedModel> load_model(const std::filesystem::path& path) {
  probe_file("model", path);  // a file that crashes libhdf5 crashes a child, not the daemon
  auto m = std::make_shared<LoadedModel>();
  {
    std::lock_guard lock(g_load_mu);
    m->file = read_model(path);
  }
  m->path = std::filesystem::absolute(path);
  const auto& p = m->file.provenance;
  std::string subject = p.contains("subject") && p["subject"].is_string() ? p["subject"].get<std::string>() : "";
  std::string created = p.contains("created_utc") && p["created_utc"].is_string()
                            ? p["created_utc"].get<std::string>()
                            : "";
  m->id = (subject.empty() ? "?" : subject) + "/" + m->file.method + "/" + (created.empty() ? "?" : created);
  const auto& r = m->file.model.ranges;
  if (r.rows() > 0 && r.cols() >= 2) {
    m->fz_lo_n = r.col(0).minCoeff();
    m->fz_hi_n = r.col(1).maxCoeff();
  }
  m->predictor = std::make_unique<Predictor>(m->file.model);
  return m;
}

}  // namespace nf::rt
