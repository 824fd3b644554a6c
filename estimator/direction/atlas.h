#pragma once
// The direction atlas: registration and feature settings, the common PCA-LDA features
// and Gaussian Bayes classifier (000 §IV–V-A), and the hierarchical classifier's second
// layer (000 §V-B, V-C): common −Fy/−Fz/zero features (C = 3, two discriminants) with
// −Fy and −Fz distributions trained per subject.
//
// Classification of a registered image vector x:
//   layer 1: posterior over the six classes from the common distributions;
//   layer 2 (when layer 1 chose −fy or −fz): a −Fy/−Fz posterior in the layer-2 features
//   splits layer 1's −fy + −fz mass. 000 trains it per subject (`subjects`, for subjects
//   whose images are in the atlas). For a subject that is not, we add a common layer
//   (`common_layer`): the same two Gaussians trained on every atlas subject's images. It
//   needs no individual training, so it keeps the classifier calibration-free.
#include <Eigen/Core>
#include <array>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "estimator/direction/bayes.h"
#include "estimator/direction/direction.h"
#include "estimator/direction/features.h"
#include "estimator/direction/pca_lda.h"
#include "estimator/direction/subject.h"

namespace nf::direction {

struct SubjectLayer {
  std::string subject;
  GaussianBayes bayes;  // classes: 0 = −fy, 1 = −fz; in the layer-2 features
};

struct TrainSettings {
  PcaLdaSettings lda;
  // Add every training image mirrored left-right, with +fx and −fx swapped: the finger of
  // the other hand (reflection maps a +fx push of one onto a −fx push of the other). It
  // doubles the fingers the atlas has seen; docs/direction.md has the effect.
  bool mirror = true;
  // Layer 1. 000 uses the ML class covariances (shrinkage 0); shrinking them 30 % toward the
  // pooled one was chosen on a development population (docs/direction.md).
  BayesSettings bayes{.shrinkage = 0.3, .ridge = 1e-6};
  BayesSettings subject_bayes{.shrinkage = 0.2, .ridge = 1e-6};  // layer 2, per subject (~20 images a class)
  bool hierarchical = true;                                      // train layer 2

  void validate() const;
};

struct Atlas {
  RegistrationConfig registration;
  FeatureSettings features;
  TrainSettings training;
  PcaLda lda;                                  // six classes, five discriminants
  GaussianBayes bayes;                         // six classes
  PcaLda lda_yz;                               // −fy, −fz, zero: two discriminants (empty if !hierarchical)
  std::vector<SubjectLayer> subjects;          // per-subject layer 2
  SubjectLayer common_layer;                   // layer 2 from every atlas subject (subject "*")
  std::vector<std::string> training_subjects;  // every subject whose images built the atlas
  std::vector<int> class_counts;               // training images per class
  nlohmann::json provenance = nlohmann::json::object();

  int resolution() const { return features.resolution; }
  bool hierarchical() const { return lda_yz.dim() > 0; }
  // The subject's own layer, or null.
  const SubjectLayer* subject_layer(const std::string& id) const;
  // The subject's own layer if it has one, else the common layer (null if !hierarchical).
  const SubjectLayer* layer_for(const std::string& id) const;
};

// X: M × N² registered image vectors (features()), labels 0..5, subjects[i] the subject
// of row i. Throws nf::Error when a class has fewer than two images.
Atlas train_atlas(const Eigen::Ref<const Eigen::MatrixXd>& X, const std::vector<int>& labels,
                  const std::vector<std::string>& subjects, const RegistrationConfig& registration,
                  const FeatureSettings& features, const TrainSettings& training = {});

struct Decision {
  int label = -1;                                // 0..5 (kClassNames)
  std::array<double, kClasses> probabilities{};  // posterior, sums to 1
  bool layer2 = false;                           // the subject layer decided between −fy and −fz
};

// `layer` may be null (layer 1 only).
Decision decide(const Atlas& atlas, const Eigen::Ref<const Eigen::VectorXd>& x, const SubjectLayer* layer = nullptr);

}  // namespace nf::direction
