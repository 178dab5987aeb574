# The mlflow tracking server's namespace. Apply in this order (README.md in infra/ has it too):
#
#   kubectl apply -f infra/mlflow/k8s/namespace.yaml
#   kubectl apply -f /somewhere/private/mlflow-secrets.yaml       # from secret.example.yaml
#   kubectl apply -f infra/mlflow/k8s/db-upgrade-job.yaml
#   kubectl -n mlops wait --for=condition=complete --timeout=600s job/mlflow-db-upgrade
#   kubectl apply -f infra/mlflow/k8s/deployment.yaml -f infra/mlflow/k8s/service.yaml
#
# The Ray pods (infra/kuberay) use MLFLOW_TRACKING_URI=http://mlflow.mlops.svc.cluster.local:5000.
apiVersion: v1
kind: Namespace
metadata:
  name: mlops
