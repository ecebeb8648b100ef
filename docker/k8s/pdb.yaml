apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: gdn
spec:
  minAvailable: 1
  selector:
    matchLabels: {app: gdn}
