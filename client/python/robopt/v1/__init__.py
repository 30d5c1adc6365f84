"""The generated gRPC stubs of robopt.v1 (`optimizer_pb2`, `optimizer_pb2_grpc`), from
proto/robopt/v1/optimizer.proto by generate_stubs.py."""
