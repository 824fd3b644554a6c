# The supervisor's unit tests link only nf_safety: it builds without the controller.
nf_add_gtest(test_safety SOURCES test_supervisor.cpp LIBS nf_safety)
