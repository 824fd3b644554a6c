nf_add_gtest(test_phantom SOURCES test_phantom.cpp LIBS nf_phantom)
nf_add_gtest(test_phantom_families SOURCES test_families.cpp LIBS nf_phantom)
