apiVersion: v1
kind: Service
metadata:
  name: gdn
  labels: {app: gdn}
spec:
  selector: {app: gdn}
  ports:
    - {name: http, port: 80, targetPort: http}
