<?xml version="1.0" encoding="UTF-8"?>
<!-- Fast DDS profile of the test run's processes (conftest.py sets it unless one is given).
     A reliable writer of small messages learns that its readers have them only from their answer
     to its next heartbeat, every 3 s by default: a node stopping waits for that (its readers'
     acknowledgements, pbvs_ros.nodes._ros.wait_for_acknowledgements), 1.7-2.9 s at every stop of
     a sim whose ground truth a test or the launcher's monitor reads. Every 100 ms, the same wait
     ends within about 0.1 s; what is sent, received and acknowledged is the same. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="pbvs_tests" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>100000000</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
