# common/ (the lowest layer): the one TOML settings reader.
nf_add_gtest(test_settings SOURCES test_settings.cpp LIBS nf_settings)
