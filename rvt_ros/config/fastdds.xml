<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS profile for rvt_ros: virtual views and camera frames are 1-8 MB, and the default
     512 KB shared-memory segment loses or delays them. A 64 MB SHM segment carries them within the
     machine; UDPv4 stays on so that clients without this profile (UDP only) still talk to us. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>rvt_shm</transport_id>
      <type>SHM</type>
      <segment_size>67108864</segment_size>
      <maxMessageSize>16777216</maxMessageSize>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>rvt_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="rvt_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>rvt_shm</transport_id>
        <transport_id>rvt_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <!-- Announce a participant every 0.5 s (default 3 s), 10 times at 50 ms when it starts (default
           5 at 100 ms). With the graph's nodes busy on 2 cores, a new participant (`rvt-ros say`)
           saw the whole graph after 2-4 s with the defaults and after at most 1.4 s with these. -->
      <builtin>
        <discovery_config>
          <initialAnnouncements>
            <count>10</count>
            <period><sec>0</sec><nanosec>50000000</nanosec></period>
          </initialAnnouncements>
          <leaseAnnouncement><sec>0</sec><nanosec>500000000</nanosec></leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
</profiles>
