"""Reads run.mcap's ROS 2 channels as a ROS 2 user's tools would: the mcap reader with the
mcap-ros2-support decoder, which parses each channel's ros2msg schema and decodes its CDR
messages by that definition (no ROS 2 install needed).

Prints one line per decoded nav_msgs/msg/Odometry:
    odom TOPIC SEC NANOSEC FRAME CHILD X Y QZ QW VX WZ
with floats in repr (shortest round trip), for tests/tests/python_client.rs to compare with
run.csv.
"""

import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory


def main():
    path = sys.argv[1]
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        odom_topics = [
            c.topic
            for c in summary.channels.values()
            if summary.schemas[c.schema_id].name == "nav_msgs/msg/Odometry"
        ]
        if not odom_topics:
            sys.exit("no nav_msgs/msg/Odometry channel")
        for schema, channel, message, odom in reader.iter_decoded_messages(topics=odom_topics):
            if schema.name != "nav_msgs/msg/Odometry":
                continue
            if schema.encoding != "ros2msg" or channel.message_encoding != "cdr":
                sys.exit(f"{channel.topic}: {schema.encoding}/{channel.message_encoding}")
            p = odom.pose.pose
            t = odom.twist.twist
            print(
                "odom",
                channel.topic,
                odom.header.stamp.sec,
                odom.header.stamp.nanosec,
                odom.header.frame_id,
                odom.child_frame_id,
                repr(p.position.x),
                repr(p.position.y),
                repr(p.orientation.z),
                repr(p.orientation.w),
                repr(t.linear.x),
                repr(t.angular.z),
            )


if __name__ == "__main__":
    main()
