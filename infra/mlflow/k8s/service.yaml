# http://mlflow.mlops.svc.cluster.local:5000 inside the cluster (the MLFLOW_TRACKING_URI of the
# Ray pods). From a laptop: kubectl -n mlops port-forward svc/mlflow 5000:5000, then
# http://localhost:5000 (the UI) and MLFLOW_TRACKING_URI=http://localhost:5000.
apiVersion: v1
kind: Service
metadata:
  name: mlflow
  namespace: mlops
  labels:
    app.kubernetes.io/name: mlflow
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: mlflow
    app.kubernetes.io/component: server
  ports:
    - name: http
      port: 5000
      targetPort: http
