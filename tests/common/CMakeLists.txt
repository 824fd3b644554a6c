# The lowest layer (common/).
nf_add_gtest(test_common SOURCES test_unique_fd.cpp test_clock.cpp LIBS nf_common)
nf_add_gtest(test_settings SOURCES test_settings.cpp LIBS nf_settings)
