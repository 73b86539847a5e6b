# A consumer of an installed insta_dm through pkg-config, with nothing but make:
#   PKG_CONFIG_PATH=<prefix>/share/pkgconfig make && ./consumer
PKG_CONFIG ?= pkg-config
CXXFLAGS ?= -O2
BUILD_DIR ?= .

ifneq ($(shell $(PKG_CONFIG) --exists insta_dm && echo yes),yes)
$(error pkg-config cannot find insta_dm; set PKG_CONFIG_PATH=<prefix>/share/pkgconfig)
endif
INSTA_DM_CFLAGS := $(shell $(PKG_CONFIG) --cflags insta_dm)
INSTA_DM_LIBS := $(shell $(PKG_CONFIG) --libs insta_dm)

$(BUILD_DIR)/consumer: main.cpp
	$(CXX) -std=c++17 $(CXXFLAGS) $(INSTA_DM_CFLAGS) -o $@ $< $(INSTA_DM_LIBS)

.PHONY: clean
clean:
	rm -f $(BUILD_DIR)/consumer
