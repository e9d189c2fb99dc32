# One scanclean-server with its session store on a persistent volume. Sessions are stateful and
# held in memory by one process, so this is a StatefulSet of one replica, not a Deployment.
# The server speaks TLS and authenticates every call (docs/security.md). Create the two
# secrets first:
#   kubectl create secret tls scanclean-tls --cert=server.pem --key=server.key
#   kubectl create secret generic scanclean-tokens --from-file=tokens=./tokens
# After changing the tokens secret (the kubelet refreshes the mounted file within a minute or
# so), re-read it without a restart: kubectl exec scanclean-0 -- kill -HUP 1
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
          # The kubelet's gRPC probe cannot speak TLS; a TCP connect tells that the server is
          # listening (it binds only after the store has opened).
          readinessProbe:
            tcpSocket: {port: grpc}
          livenessProbe:
            tcpSocket: {port: grpc}
            periodSeconds: 20
          resources:
            requests: {cpu: "2", memory: 4Gi}
            limits: {memory: 16Gi}
          volumeMounts:
            - {name: data, mountPath: /var/lib/scanclean}
            - {name: tls, mountPath: /etc/scanclean/tls, readOnly: true}
            - {name: tokens, mountPath: /etc/scanclean/tokens, readOnly: true}
      volumes:
        - name: tls
          secret: {secretName: scanclean-tls, defaultMode: 0440}
        - name: tokens
          secret: {secretName: scanclean-tokens, defaultMode: 0440}
      securityContext:
        fsGroup: 999  # the scanclean group of the image (deploy/Containerfile)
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
