#include "runtime/profile.hpp"

#include "runtime/context.hpp"

namespace magicvo {

void StageProfile::add(const std::string& name, double seconds) {
  for (Stage& stage : stages_)
    if (stage.name == name) {
      stage.seconds += seconds;
      ++stage.calls;
      return;
    }
  stages_.push_back({name, seconds, 1});
}

ProfiledStage::ProfiledStage(Context& context, const char* name) : name_(name) {
  StageProfile& profile = context.profile();
  if (!profile.enabled() || profile.open()) return;
  context_ = &context;
  profile.set_open(true);
  context.finish();  // what was queued before belongs to an earlier stage
  start_ = std::chrono::steady_clock::now();
}

ProfiledStage::~ProfiledStage() {
  if (context_ == nullptr) return;
  try {
    context_->finish();
  } catch (...) {  // a destructor must not throw; the queue's error reaches the next blocking call
  }
  StageProfile& profile = context_->profile();
  profile.add(name_, std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count());
  profile.set_open(false);
}

}  // namespace magicvo
