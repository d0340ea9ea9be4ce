<?xml version="1.0" encoding="UTF-8"?>
<!-- Fast DDS participant profile for a graph split over machines (README, "Across machines").
     300 kB images arrive as UDP datagrams of 64 kB: with the kernel's default receive buffer
     (212 kB) a burst overflows it, and every topic of the participant loses datagrams; a reliable
     writer of small history then has to skip what it no longer holds. Larger socket buffers (the
     kernel caps them at net.core.rmem_max / wmem_max: raise those too) keep the datagrams.
     Use: FASTRTPS_DEFAULT_PROFILES_FILE=<this file> on every machine. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="pbvs_across_hosts" is_default_profile="true">
    <rtps>
      <sendSocketBufferSize>4194304</sendSocketBufferSize>
      <listenSocketBufferSize>4194304</listenSocketBufferSize>
    </rtps>
  </participant>
</profiles>
