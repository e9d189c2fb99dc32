# One scanclean-server with its session store on a persistent volume. Sessions are stateful and
# held in memory by one process, so this is a StatefulSet of one replica, not a Deployment.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: scanclean
spec:
  serviceName: scanclean
  replicas: 1
  selector:
    matchLabels: {app: scanclean}
  template:
    metadata:
      labels: {app: scanclean}
    spec:
      terminationGracePeriodSeconds: 30
      containers:
        - name: server
          image: scanclean:latest
          ports:
            - {name: grpc, containerPort: 50051}
          readinessProbe:
            grpc: {port: 50051}
          livenessProbe:
            grpc: {port: 50051}
            periodSeconds: 20
          resources:
            requests: {cpu: "2", memory: 4Gi}
            limits: {memory: 16Gi}
          volumeMounts:
            - {name: data, mountPath: /var/lib/scanclean}
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: [ReadWriteOnce]
        resources:
          requests: {storage: 20Gi}
---
apiVersion: v1
kind: Service
metadata:
  name: scanclean
spec:
  selector: {app: scanclean}
  ports:
    - {name: grpc, port: 50051, targetPort: grpc}
