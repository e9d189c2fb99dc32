# The volume layer (paper §5.7): the distance volume and its diffusion, the narrow band of MLS
# distances, rim detection.
scanclean_test(volume_test
  SOURCES
    distance_volume_test.cc
    narrow_band_test.cc
    hole_detection_test.cc
    zero_set_test.cc
  LIBS scanclean_volume)
