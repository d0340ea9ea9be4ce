<?xml version="1.0" encoding="UTF-8"?>
<!-- Fast DDS participant profile for large images on one machine (README, "Recording"): an HD
     camera (1920x1080 mono8 at 30 Hz, 62 MB/s) to its readers over shared memory. The default
     shared-memory segment of each participant is 512 kB, a quarter of one 2 MB image; a 32 MB
     segment holds a reliable writer's whole history of 10 such images. That is what it changes:
     Fast DDS still cuts each message to the smallest limit of the participant's transports, UDP's
     64 kB while UDP stays built in, so maxMessageSize below does not make the pieces larger. Less
     CPU per MB received (`pbvs bench bag`, the keys hd_sink_cpu_ms_per_MB_large_data and
     recorder_cpu_over_writer_large_data). The built-in transports (shared memory and UDP) stay,
     so the profile joins processes without it and other machines as before.
     Use: FASTRTPS_DEFAULT_PROFILES_FILE=<this file> on every process of the stream, publisher and
     subscribers alike (each participant sizes its own segment). -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>pbvs_shm_large</transport_id>
      <type>SHM</type>
      <segment_size>33554432</segment_size>
      <maxMessageSize>4194304</maxMessageSize>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="pbvs_large_data" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>pbvs_shm_large</transport_id>
      </userTransports>
      <useBuiltinTransports>true</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
