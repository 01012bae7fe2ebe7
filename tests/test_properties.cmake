# Read by ctest after the discovered tests (tests/CMakeLists.txt), whose names are in
# magicvo_tests_TESTS: the labels that the scripts select by, and the costs that order the run.
#
# Labels, by test suite:
#   once       what does not depend on the GEMM backend: the model's surroundings (MPI ranks, evo, the
#              dataset layouts and trajectory formats, the
#              install, export, video, the kills of a run, checked outputs and inputs, the run
#              folder's owner, checkpoint files, the command line, configs, device selection,
#              rendering, pretrained weights converted and loaded by name, the kinds of errors; the
#              Docs.* and Python.Package tests get it
#              where they are added). They compare runs of one
#              backend with each other or touch no GEMM, so scripts/test.sh runs them in its first
#              pass only (ctest -LE once after).
#   cpu_paths  what takes its figures from the libraries that pick code by CPU (OpenBLAS, PoCL, the
#              host skinny products): kernels, layers, GEMMs, gradient checks, optimizers, the
#              model's steps, PyTorch parity, device limits, N ranks against one process.
#              scripts/cpu-paths.sh runs them on other CPUs' code paths (ctest -L cpu_paths).
set(magicvo_once_suites "^(Distributed|Install|Export|Footage|Evo|Layouts|TumFormat|Teardown|Outputs|Inputs|RunFolder|Checkpoint|CommandLine|Config|DeviceSelection|Synth|Pretrained|ErrorKinds)\\.|^Resume\\.RandomKills")
set(magicvo_cpu_paths_suites "^(Gemm|Shapes/GemmShapes|GemmBackend|HostSkinny|Conv2d|FlowNetEncoder|Lstm|BatchNorm|Dropout|Linear|PoseHead|PoseLoss|GradCheck|GradClip|Optimizers|Reductions|ParameterPacking|PyTorchParity|MagicVOModel|DeviceLimits|Elementwise|Tensor|Launch)\\.|^Distributed\\.(TwoRanksOfTwoWindows|AResumedRun)")
foreach(test IN LISTS magicvo_tests_TESTS)
  set(labels "")
  if(test MATCHES "${magicvo_once_suites}")
    list(APPEND labels once)
  endif()
  if(test MATCHES "${magicvo_cpu_paths_suites}")
    list(APPEND labels cpu_paths)
  endif()
  if(labels)
    set_tests_properties("${test}" PROPERTIES LABELS "${labels}")
  endif()
endforeach()

# Rough seconds of the longest tests on a 2-core machine, so that they are scheduled first (ctest
# runs the highest COST first): a fresh checkout has no cost data from earlier runs, and a
# two-minute test drawn last leaves one core idle while it runs. Only the order depends on them.
foreach(entry
    "Resume.RandomKillsAllResumeToTheSameRun;120"
    "Teardown.AProcessLeavingWorkQueuedExitsCleanlyWithAColdKernelCache;50"
    "Distributed.AResumedRunContinuesOnAnotherNumberOfRanks;23"
    "Synth.TheRoadFollowsEveryKittiTrajectoryUpAndDown;19"
    "Install.AProgramBuiltAgainstTheInstallPredictsAsMagicvoPredictDoes;17"
    "Pretrained.FlowNetPytorchCheckpointsConvertAndLoadByName;17"
    "Conv2d.ForwardAndBackwardMatchTheReferenceInFloat;40"
    "Conv2d.ForwardAndBackwardMatchTheReferenceInDouble;40"
    "GradCheck.EveryCheckPassesAndEveryTensorIsCheckedInDouble;30"
    "Python.Package;25")
  list(GET entry 0 test)
  list(GET entry 1 seconds)
  set_tests_properties("${test}" PROPERTIES COST ${seconds})
endforeach()
