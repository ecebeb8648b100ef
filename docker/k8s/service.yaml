apiVersion: v1
kind: Service
metadata:
  name: gdn
  labels: {app: gdn}
spec:
  selector: {app: gdn}
  ports:
    - {name: http, port: 80, targetPort: http}
    # gRPC's HTTP/2 connections are long-lived: a Service spreads connections, not calls
    # (use a headless Service or an L7 proxy to spread calls over pods)
    - {name: grpc, port: 50051, targetPort: grpc, appProtocol: kubernetes.io/h2c}
