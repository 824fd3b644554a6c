#include "estimator/direction/atlas.h"

#include <map>
#include <set>

#include "common/error.h"

namespace nf::direction {

void TrainSettings::validate() const {
  lda.validate();
  bayes.validate();
  subject_bayes.validate();
}

const SubjectLayer* Atlas::subject_layer(const std::string& id) const {
  for (const SubjectLayer& s : subjects)
    if (s.subject == id) return &s;
  return nullptr;
}

const SubjectLayer* Atlas::layer_for(const std::string& id) const {
  if (!hierarchical()) return nullptr;
  const SubjectLayer* own = subject_layer(id);
  return own ? own : &common_layer;
}

Atlas train_atlas(const Eigen::Ref<const Eigen::MatrixXd>& X, const std::vector<int>& labels,
                  const std::vector<std::string>& subjects, const RegistrationConfig& registration,
                  const FeatureSettings& features, const TrainSettings& training) {
  training.validate();
  features.validate();
  registration.validate();
  const Eigen::Index M = X.rows();
  if (Eigen::Index(labels.size()) != M || Eigen::Index(subjects.size()) != M)
    throw Error("atlas: " + std::to_string(M) + " images, " + std::to_string(labels.size()) + " labels and " +
                std::to_string(subjects.size()) + " subject names");
  if (X.cols() != Eigen::Index(features.resolution) * features.resolution)
    throw Error("atlas: image vectors have " + std::to_string(X.cols()) + " entries, expected " +
                std::to_string(features.resolution * features.resolution) + " (resolution " +
                std::to_string(features.resolution) + ")");
  Atlas a;
  a.registration = registration;
  a.features = features;
  a.training = training;
  a.class_counts.assign(kClasses, 0);
  for (int l : labels) {
    if (l < 0 || l >= kClasses) throw Error("atlas: label " + std::to_string(l) + " is not a direction");
    ++a.class_counts[size_t(l)];
  }
  for (int c = 0; c < kClasses; ++c)
    if (a.class_counts[size_t(c)] < 2)
      throw Error(std::string("atlas: class ") + class_name(c) + " has " + std::to_string(a.class_counts[size_t(c)]) +
                  " training images, expected at least 2");
  {
    std::set<std::string> seen;
    for (const auto& s : subjects)
      if (seen.insert(s).second) a.training_subjects.push_back(s);
  }

  // Layers 1 and the common layer 2 learn from the (optionally mirrored) set; the
  // per-subject layers from each subject's own images only.
  const int N = features.resolution;
  Eigen::MatrixXd Xm;
  std::vector<int> lm = labels;
  if (training.mirror) {
    Xm.resize(2 * M, X.cols());
    Xm.topRows(M) = X;
    for (Eigen::Index i = 0; i < M; ++i) {
      for (int y = 0; y < N; ++y) Xm.row(M + i).segment(y * N, N) = X.row(i).segment(y * N, N).reverse();
      const int l = labels[size_t(i)];
      lm.push_back(l == kPlusFx ? kMinusFx : l == kMinusFx ? kPlusFx : l);
    }
  }
  const Eigen::Ref<const Eigen::MatrixXd> Xa = training.mirror ? Eigen::Ref<const Eigen::MatrixXd>(Xm) : X;
  Eigen::MatrixXd F;
  a.lda = fit_pca_lda(Xa, lm, kClasses, training.lda, &F);
  a.bayes = GaussianBayes::fit(F, lm, kClasses, training.bayes);

  if (training.hierarchical) {
    // Layer 2 features: LDA of −fy, −fz and zero alone (000 §V-B).
    std::vector<Eigen::Index> rows;
    std::vector<int> yz;
    for (Eigen::Index i = 0; i < Xa.rows(); ++i) {
      const int l = lm[size_t(i)];
      if (l == kMinusFy || l == kMinusFz || l == kZero) {
        rows.push_back(i);
        yz.push_back(l == kMinusFy ? 0 : l == kMinusFz ? 1 : 2);
      }
    }
    Eigen::MatrixXd Xyz(Eigen::Index(rows.size()), X.cols());
    for (size_t j = 0; j < rows.size(); ++j) Xyz.row(Eigen::Index(j)) = Xa.row(rows[j]);
    Eigen::MatrixXd Fyz;
    a.lda_yz = fit_pca_lda(Xyz, yz, 3, training.lda, &Fyz);
    if (a.lda_yz.dim() != 2) {  // degenerate images (fewer than two dimensions): no layer 2
      a.lda_yz = PcaLda{};
      a.training.hierarchical = false;
      return a;
    }
    // Common layer: −fy and −fz distributions of every atlas subject.
    {
      std::vector<Eigen::Index> idx;
      std::vector<int> ls;
      for (size_t j = 0; j < rows.size(); ++j)
        if (yz[j] < 2) idx.push_back(Eigen::Index(j)), ls.push_back(yz[j]);
      Eigen::MatrixXd Fc(Eigen::Index(idx.size()), Fyz.cols());
      for (size_t q = 0; q < idx.size(); ++q) Fc.row(Eigen::Index(q)) = Fyz.row(idx[q]);
      a.common_layer = {"*", GaussianBayes::fit(Fc, ls, 2, training.bayes)};
    }
    // Per subject: −fy and −fz distributions in those features (000 §V-C).
    std::map<std::string, std::vector<size_t>> by_subject;
    for (size_t j = 0; j < rows.size(); ++j)
      if (yz[j] < 2 && rows[j] < M) by_subject[subjects[size_t(rows[j])]].push_back(j);
    for (const std::string& sid : a.training_subjects) {
      const auto it = by_subject.find(sid);
      if (it == by_subject.end()) continue;
      Eigen::MatrixXd Fs(Eigen::Index(it->second.size()), Fyz.cols());
      std::vector<int> ls;
      int n0 = 0, n1 = 0;
      for (size_t q = 0; q < it->second.size(); ++q) {
        Fs.row(Eigen::Index(q)) = Fyz.row(Eigen::Index(it->second[q]));
        ls.push_back(yz[it->second[q]]);
        (ls.back() == 0 ? n0 : n1)++;
      }
      if (n0 < 3 || n1 < 3) continue;  // too few to train this subject's layer
      a.subjects.push_back({sid, GaussianBayes::fit(Fs, ls, 2, training.subject_bayes)});
    }
  }
  return a;
}

Decision decide(const Atlas& atlas, const Eigen::Ref<const Eigen::VectorXd>& x, const SubjectLayer* layer) {
  Decision d;
  const Eigen::VectorXd p = atlas.bayes.posterior(atlas.lda.project(x));
  for (int c = 0; c < kClasses; ++c) d.probabilities[size_t(c)] = p[c];
  Eigen::Index best = 0;
  p.maxCoeff(&best);
  d.label = int(best);
  if (layer && atlas.lda_yz.dim() > 0 && (d.label == kMinusFy || d.label == kMinusFz)) {
    const Eigen::VectorXd q = layer->bayes.posterior(atlas.lda_yz.project(x));
    const double mass = p[kMinusFy] + p[kMinusFz];
    d.probabilities[kMinusFy] = mass * q[0];
    d.probabilities[kMinusFz] = mass * q[1];
    d.label = q[0] >= q[1] ? kMinusFy : kMinusFz;
    d.layer2 = true;
  }
  return d;
}

}  // namespace nf::direction
