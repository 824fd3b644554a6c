nf_add_gtest(test_client SOURCES test_client.cpp LIBS nf_client)
