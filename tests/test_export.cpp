// Models that leave MagicVO-CL and come back: a checkpoint exported to PyTorch
// (scripts/export_torch.py) and to ONNX predicts a rendered sequence as `magicvo predict` does
// (1e-5 and 1e-4), and a PyTorch state_dict imported (scripts/import_torch.py) starts a training
// run here with every parameter it holds.
#include <gtest/gtest.h>

#include <cmath>

#include "core/process.hpp"
#include "datasets/footage.hpp"
#include "datasets/preprocess.hpp"
#include "io/hdf5.hpp"
#include "test_support.hpp"
#include "trainer_support.hpp"
#include "trainers/evaluation.hpp"
#include "trainers/trainer.hpp"

namespace magicvo {
namespace {

bool torch_available() {
  std::string output;
  if (run_command("/usr/bin/python3 -c 'import torch, h5py, yaml' 2>&1", output) == 0) return true;
  if (testing::full_run_required()) ADD_FAILURE() << "PyTorch, h5py or PyYAML missing: " << output;
  return false;
}

// The interpreter with onnxruntime: $MAGICVO_ONNX_PYTHON, else the tree's venv (scripts/setup.sh).
std::string onnx_python() {
  if (const char* python = std::getenv("MAGICVO_ONNX_PYTHON")) return python;
  const std::string venv = std::string(MAGICVO_SOURCE_DIR) + "/.venv-onnx/bin/python";
  return fs::exists(venv) ? venv : "/usr/bin/python3";
}

// A checkpoint of 3 steps of the tiny configuration with standardised poses, so the export
// carries both the input normalisation and the pose statistics.
std::string trained_checkpoint(const fs::path& work) {
  TrainOptions train;
  train.config = config_with(work, "standardized", {{"model.standardize_pose", "true"}});
  train.data = dataset();
  train.out = (work / "run").string();
  train.max_steps = 3;
  train.quiet = true;
  return run_training(train).last_checkpoint;
}

TEST(Export, PyTorchAndOnnxPredictASequenceAsMagicvoDoes) {
  if (!torch_available()) GTEST_SKIP() << "no PyTorch";
  const fs::path work = scratch("export");
  const std::string checkpoint = trained_checkpoint(work);
  LoadedModel loaded = load_trained_model(checkpoint, "");
  // The frames as training reads them, before the normalisation: what the exported graph takes.
  const auto images = image_files_in((fs::path(dataset()) / "sequences/01/image_2").string());
  const FrameSize size{loaded.config.model.input_width, loaded.config.model.input_height};
  std::vector<float> frames;
  for (const auto& image : images) {
    const auto frame = load_frame(image, size);
    frames.insert(frames.end(), frame.begin(), frame.end());
  }
  {
    Hdf5File file((work / "frames.h5").string(), Hdf5File::Mode::kCreate);
    file.write<float>("/frames", {images.size(), 3, size.height, size.width}, frames);
    file.write<int64_t>("/window", {1}, {int64_t(loaded.default_window())});
    file.close();
  }
  KittiSequence sequence;
  sequence.id = "01";
  sequence.images = images;
  const auto ours =
      predict_sequence(*loaded.model, sequence, size, loaded.stats, loaded.default_window(), loaded.config.data.batch);

  std::string output;
  ASSERT_EQ(run_command(fmt::format("/usr/bin/python3 {}/scripts/export_torch.py '{}' '{}' --onnx '{}' 2>&1",
                                    MAGICVO_SOURCE_DIR, checkpoint, (work / "model.pt").string(),
                                    (work / "model.onnx").string()),
                        output),
            0)
      << output;
  ASSERT_EQ(run_command(fmt::format("'{}' {}/tests/scripts/check_export.py '{}' '{}' '{}' '{}' 2>&1", onnx_python(),
                                    MAGICVO_SOURCE_DIR, (work / "model.pt").string(), (work / "model.onnx").string(),
                                    (work / "frames.h5").string(), (work / "result.h5").string()),
                        output),
            0)
      << output;
  const Hdf5File result((work / "result.h5").string(), Hdf5File::Mode::kRead);
  auto compare = [&](const std::string& name, double tolerance) {
    const std::vector<double> theirs = result.read<double>("/" + name);
    ASSERT_EQ(theirs.size(), ours.relatives.size() * 6) << name;
    double worst = 0, scale = 0;
    for (size_t i = 0; i < ours.relatives.size(); ++i)
      for (size_t k = 0; k < 6; ++k) {
        worst = std::max(worst, std::abs(theirs[i * 6 + k] - ours.relatives[i][k]));
        scale = std::max(scale, std::abs(ours.relatives[i][k]));
      }
    std::printf("%s against magicvo predict: largest difference %.3g (largest pose component %.3g)\n", name.c_str(),
                worst, scale);
    EXPECT_LE(worst, tolerance * std::max(scale, 1.0)) << name;
  };
  compare("torch", 1e-5);
  if (result.exists("/onnx")) {
    compare("onnx", 1e-4);
  } else if (testing::full_run_required()) {
    ADD_FAILURE() << "onnxruntime is not installed for " << onnx_python() << " (scripts/setup.sh makes .venv-onnx)";
  } else {
    std::printf("ONNX part skipped: %s", output.c_str());
  }
}

TEST(Export, AnImportedPyTorchModelStartsATrainingRunWithEveryParameter) {
  if (!torch_available()) GTEST_SKIP() << "no PyTorch";
  const fs::path work = scratch("import");
  const std::string checkpoint = trained_checkpoint(work);
  std::string output;
  ASSERT_EQ(run_command(fmt::format("/usr/bin/python3 {0}/scripts/export_torch.py '{1}' '{2}' 2>&1 && "
                                    "/usr/bin/python3 {0}/scripts/import_torch.py '{2}' '{3}' 2>&1",
                                    MAGICVO_SOURCE_DIR, checkpoint, (work / "model.pt").string(),
                                    (work / "imported.h5").string()),
                        output),
            0)
      << output;
  // One step of SGD at 1e-12 moves no parameter by a visible amount: the run's parameters are the imported ones.
  TrainOptions train;
  train.config = config_with(work, "fine_tune", {{"model.standardize_pose", "true"}, {"model.seed", "99"},
                                                 {"optimizer.type", "sgd"}, {"optimizer.learning_rate", "1e-12"}});
  train.data = dataset();
  train.out = (work / "fine-tune").string();
  train.pretrained = (work / "imported.h5").string();
  train.max_steps = 1;
  train.quiet = true;
  const std::string tuned = run_training(train).last_checkpoint;
  const auto before = contents(checkpoint), after = contents(tuned);
  size_t compared = 0;
  for (const auto& [name, values] : before) {
    if (name.rfind("/model/", 0) != 0) continue;
    ASSERT_TRUE(after.count(name)) << name;
    const auto& other = after.at(name);
    ASSERT_EQ(values.size(), other.size()) << name;
    double difference = 0, norm = 0;
    for (size_t i = 0; i < values.size(); ++i)
      difference = std::max(difference, std::abs(values[i] - other[i])), norm = std::max(norm, std::abs(values[i]));
    EXPECT_LE(difference, 1e-6 * norm) << name;
    ++compared;
  }
  EXPECT_GE(compared, 20u);
}

}  // namespace
}  // namespace magicvo
