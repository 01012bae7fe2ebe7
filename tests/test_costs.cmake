# Read by ctest after the discovered tests (tests/CMakeLists.txt): rough seconds of the longest
# tests on a 2-core machine, so that they are scheduled first. Only the order depends on them.
foreach(entry
    "Resume.RandomKillsAllResumeToTheSameRun;120"
    "Teardown.AProcessLeavingWorkQueuedExitsCleanlyWithAColdKernelCache;50"
    "Distributed.AResumedRunContinuesOnAnotherNumberOfRanks;23"
    "Synth.TheRoadFollowsEveryKittiTrajectoryUpAndDown;19"
    "Install.AProgramBuiltAgainstTheInstallPredictsAsMagicvoPredictDoes;17"
    "Pretrained.FlowNetPytorchCheckpointsConvertAndLoadByName;17")
  list(GET entry 0 test)
  list(GET entry 1 seconds)
  set_tests_properties("${test}" PROPERTIES COST ${seconds})
endforeach()
